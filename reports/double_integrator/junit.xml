<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="4" failures="0" errors="0" skipped="0" time="3.327">
  <testsuite name="pcbf-certify double_integrator" tests="4" failures="0" errors="0" skipped="0" time="3.327" timestamp="2026-12-13T10:57:57Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="60a42f491b173584eee0d8275e95e98799d6272fec5f138caf2d9e47a3d5b017" />
      <property name="system_fingerprint" value="8e674085a94443e0609402c21a5d897e34cd27ac3ea17a870e37d1af0128302e" />
    </properties>
    <testcase classname="pcbf_certify.double_integrator" name="grid" time="0.487">
      <system-out>passed: no violation on 1000000 points (402172 in C); min c = 0.0002367
figures: {"area_C": 57.912768, "area_S": 100.160064, "area_h": 99.704448, "box": {"hi": [6.0, 6.0], "lo": [-6.0, -6.0]}, "cell_volume": 0.000144, "clusters": [], "clusters_total": 0, "coverage": 0.9706468694338384, "evaluations": {"condition": 402172, "network": 692392, "outside_by_h": 307608}, "kernel_area": 59.62847939999439, "kernel_area_grid": 59.664096, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.0002367458670776701, "non_finite": 0, "points": 1000000, "points_in_C": 402172, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [-0.041999999999999815, -3.09]}, {"x": [-2.49, -2.166]}, {"x": [0.22200000000000042, -3.174]}, {"x": [0.5700000000000003, -3.282]}, {"x": [-0.5819999999999999, -2.91]}, {"x": [-0.2939999999999996, -3.006]}, {"x": [1.0140000000000002, -3.414]}, {"x": [-3.57, -1.6020000000000003]}, {"x": [1.6020000000000003, -3.582]}, {"x": [1.266, -3.486]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="nlp" time="0.788">
      <system-out>passed: no counterexample from 100 starts (0 failed solves); best t* = 2.605e-06
figures: {"best_t": 2.6050317044200045e-06, "best_x": [-0.09154725820762105, -3.074022979648715], "build_seconds": 0.06335983799726819, "candidates": 0, "failed_solves": 0, "margin": 0.0, "rechecked": 0, "return_statuses": {"Solve_Succeeded": 100}, "seconds_per_start": 0.00721116640001128, "seeded_starts": 47, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="proof" time="1.985">
      <system-out>passed: proved on C: c &gt;= 4.11e-09 (margin 0), 20724 boxes, rounding accounted
figures: {"boxes_evaluated": 20724, "boxes_per_second": 10437.86388733976, "c_lower_bound": 4.110198626464328e-09, "level": 0.0, "margin": 0.0, "max_depth": 22, "mean_value_form": true, "outside_boxes": 3035, "outside_volume": 84.1174777597189, "proved_boxes": 7839, "proved_volume": 59.882522240281105, "state_volume": 144.0, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="edge" time="0.039">
      <system-out>passed: h_theta &lt; 0 on all 4 faces of X (ub -0.2), 256 boxes
figures: {"boxes_evaluated": 256, "faces": [{"boxes": 64, "coordinate": "p", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "p", "side": "hi", "status": "proved", "value": 6.0}, {"boxes": 64, "coordinate": "v", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "v", "side": "hi", "status": "proved", "value": 6.0}], "h_theta_upper_bound": -0.20000000161209364, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
  </testsuite>
</testsuites>