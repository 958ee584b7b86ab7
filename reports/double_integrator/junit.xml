<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="4" failures="0" errors="0" skipped="0" time="3.287">
  <testsuite name="pcbf-certify double_integrator" tests="4" failures="0" errors="0" skipped="0" time="3.287" timestamp="2026-12-13T06:54:51Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="e8d70b2e215912e1f7f6b04d20cf7144d90305c25bcc9d7e8337af3e94da1ea4" />
      <property name="system_fingerprint" value="8e674085a94443e0609402c21a5d897e34cd27ac3ea17a870e37d1af0128302e" />
    </properties>
    <testcase classname="pcbf_certify.double_integrator" name="grid" time="1.915">
      <system-out>passed: no violation on 1000000 points (362554 in C); min c = 0.00237
figures: {"area_C": 52.207776, "area_S": 100.160064, "area_h": 99.704448, "box": {"hi": [6.0, 6.0], "lo": [-6.0, -6.0]}, "cell_volume": 0.000144, "clusters": [], "clusters_total": 0, "coverage": 0.8750283587637027, "kernel_area": 59.62847939999439, "kernel_area_grid": 59.664096, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.002369954906571159, "non_finite": 0, "points": 1000000, "points_in_C": 362554, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [-4.566, -0.702]}, {"x": [-0.8700000000000001, -2.586]}, {"x": [4.59, 0.6660000000000004]}, {"x": [1.5659999999999998, -3.378]}, {"x": [-2.478, -1.9859999999999998]}, {"x": [-1.5899999999999999, 3.378]}, {"x": [1.8179999999999996, -3.45]}, {"x": [0.8099999999999996, 2.5980000000000008]}, {"x": [2.4540000000000006, 1.9859999999999998]}, {"x": [-1.266, 3.282]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="nlp" time="0.555">
      <system-out>passed: no counterexample from 100 starts (0 failed solves); best t* = 0.002152
figures: {"best_t": 0.002152243794446924, "best_x": [-4.56002491949416, -0.711692901259807], "build_seconds": 0.06062026100062212, "candidates": 0, "failed_solves": 0, "margin": 0.0, "rechecked": 0, "return_statuses": {"Solve_Succeeded": 100}, "seconds_per_start": 0.004914023920000545, "seeded_starts": 38, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="proof" time="0.747">
      <system-out>passed: proved on C: c &gt;= 3.577e-06 (margin 0), 7970 boxes, rounding accounted
figures: {"boxes_evaluated": 7970, "boxes_per_second": 10669.706612901788, "c_lower_bound": 3.576935068720296e-06, "level": 0.0, "margin": 0.0, "max_depth": 10, "mean_value_form": true, "outside_boxes": 1429, "outside_volume": 89.20939636230469, "proved_boxes": 3068, "proved_volume": 54.79060363769531, "state_volume": 144.0, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="edge" time="0.040">
      <system-out>passed: h_theta &lt; 0 on all 4 faces of X (ub -0.2), 256 boxes
figures: {"boxes_evaluated": 256, "faces": [{"boxes": 64, "coordinate": "p", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "p", "side": "hi", "status": "proved", "value": 6.0}, {"boxes": 64, "coordinate": "v", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "v", "side": "hi", "status": "proved", "value": 6.0}], "h_theta_upper_bound": -0.20000000000865767, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
  </testsuite>
</testsuites>