<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="4" failures="0" errors="0" skipped="0" time="3.311">
  <testsuite name="pcbf-certify double_integrator" tests="4" failures="0" errors="0" skipped="0" time="3.311" timestamp="2026-12-13T08:29:22Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="7e8b77174e88e25d6f86805cb276b9f028c9d6f5df41aa321ce352ceaa02761d" />
      <property name="system_fingerprint" value="8e674085a94443e0609402c21a5d897e34cd27ac3ea17a870e37d1af0128302e" />
    </properties>
    <testcase classname="pcbf_certify.double_integrator" name="grid" time="0.512">
      <system-out>passed: no violation on 1000000 points (400364 in C); min c = 0.0008714
figures: {"area_C": 57.652416, "area_S": 100.160064, "area_h": 99.704448, "box": {"hi": [6.0, 6.0], "lo": [-6.0, -6.0]}, "cell_volume": 0.000144, "clusters": [], "clusters_total": 0, "coverage": 0.9662832400913273, "evaluations": {"condition": 400364, "network": 692392, "outside_by_h": 307608}, "kernel_area": 59.62847939999439, "kernel_area_grid": 59.664096, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.0008714231068839839, "non_finite": 0, "points": 1000000, "points_in_C": 400364, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [0.9779999999999998, -3.402]}, {"x": [-4.77, -0.46199999999999974]}, {"x": [0.6180000000000003, -3.294]}, {"x": [0.30600000000000005, -3.198]}, {"x": [2.4060000000000006, -3.798]}, {"x": [2.0459999999999994, -3.702]}, {"x": [1.782, -3.63]}, {"x": [2.6820000000000004, -3.87]}, {"x": [1.4820000000000002, -3.546]}, {"x": [4.782, 0.42600000000000016]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="nlp" time="0.816">
      <system-out>passed: no counterexample from 100 starts (0 failed solves); best t* = 0.0005638
figures: {"best_t": 0.0005637964836902823, "best_x": [0.6853850024109824, -3.314949556305893], "build_seconds": 0.06242634699992777, "candidates": 0, "failed_solves": 0, "margin": 0.0, "rechecked": 0, "return_statuses": {"Solve_Succeeded": 100}, "seconds_per_start": 0.007506728719999955, "seeded_starts": 43, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="proof" time="1.913">
      <system-out>passed: proved on C: c &gt;= 4.808e-07 (margin 0), 19292 boxes, rounding accounted
figures: {"boxes_evaluated": 19292, "boxes_per_second": 10083.15796545566, "c_lower_bound": 4.807836700776923e-07, "level": 0.0, "margin": 0.0, "max_depth": 14, "mean_value_form": true, "outside_boxes": 2736, "outside_volume": 84.41173553466797, "proved_boxes": 7422, "proved_volume": 59.58826446533203, "state_volume": 144.0, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="edge" time="0.042">
      <system-out>passed: h_theta &lt; 0 on all 4 faces of X (ub -0.2), 256 boxes
figures: {"boxes_evaluated": 256, "faces": [{"boxes": 64, "coordinate": "p", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "p", "side": "hi", "status": "proved", "value": 6.0}, {"boxes": 64, "coordinate": "v", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "v", "side": "hi", "status": "proved", "value": 6.0}], "h_theta_upper_bound": -0.2000061701094854, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
  </testsuite>
</testsuites>