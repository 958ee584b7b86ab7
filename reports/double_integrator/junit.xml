<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="4" failures="0" errors="0" skipped="0" time="3.959">
  <testsuite name="pcbf-certify double_integrator" tests="4" failures="0" errors="0" skipped="0" time="3.959" timestamp="2026-12-13T08:52:28Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="afb85f78470042990537dcc847d28cbbd6cefe9d5954448c4eec5a10c0910543" />
      <property name="system_fingerprint" value="8e674085a94443e0609402c21a5d897e34cd27ac3ea17a870e37d1af0128302e" />
    </properties>
    <testcase classname="pcbf_certify.double_integrator" name="grid" time="0.768">
      <system-out>passed: no violation on 1000000 points (398919 in C); min c = 0.002333
figures: {"area_C": 57.444336, "area_S": 100.160064, "area_h": 99.704448, "box": {"hi": [6.0, 6.0], "lo": [-6.0, -6.0]}, "cell_volume": 0.000144, "clusters": [], "clusters_total": 0, "coverage": 0.9627957155338447, "evaluations": {"condition": 398919, "network": 692392, "outside_by_h": 307608}, "kernel_area": 59.62847939999439, "kernel_area_grid": 59.664096, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.00233345077228575, "non_finite": 0, "points": 1000000, "points_in_C": 398919, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [-0.3179999999999996, 3.1980000000000004]}, {"x": [-0.05400000000000027, 3.1140000000000008]}, {"x": [-0.4740000000000002, -2.922]}, {"x": [4.77, 0.48599999999999977]}, {"x": [-0.07800000000000029, -3.054]}, {"x": [1.4939999999999998, 2.574]}, {"x": [2.346, -3.762]}, {"x": [0.22200000000000042, -3.15]}, {"x": [0.726, -3.306]}, {"x": [-0.75, -2.826]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="nlp" time="0.829">
      <system-out>passed: no counterexample from 100 starts (0 failed solves); best t* = 0.002029
figures: {"best_t": 0.0020286521734782857, "best_x": [-0.20829466018862566, 3.1635954564097895], "build_seconds": 0.0629027409995615, "candidates": 0, "failed_solves": 0, "margin": 0.0, "rechecked": 0, "return_statuses": {"Solve_Succeeded": 100}, "seconds_per_start": 0.007624825710008736, "seeded_starts": 50, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="proof" time="2.295">
      <system-out>passed: proved on C: c &gt;= 3.628e-06 (margin 0), 15724 boxes, rounding accounted
figures: {"boxes_evaluated": 15724, "boxes_per_second": 6852.337034302427, "c_lower_bound": 3.6279133679845135e-06, "level": 0.0, "margin": 0.0, "max_depth": 12, "mean_value_form": true, "outside_boxes": 2248, "outside_volume": 84.57144927978516, "proved_boxes": 6126, "proved_volume": 59.428550720214844, "state_volume": 144.0, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="edge" time="0.039">
      <system-out>passed: h_theta &lt; 0 on all 4 faces of X (ub -0.2), 256 boxes
figures: {"boxes_evaluated": 256, "faces": [{"boxes": 64, "coordinate": "p", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "p", "side": "hi", "status": "proved", "value": 6.0}, {"boxes": 64, "coordinate": "v", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "v", "side": "hi", "status": "proved", "value": 6.0}], "h_theta_upper_bound": -0.20000137680351068, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
  </testsuite>
</testsuites>