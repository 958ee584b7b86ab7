<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="4" failures="0" errors="0" skipped="0" time="3.120">
  <testsuite name="pcbf-certify inverted_pendulum" tests="4" failures="0" errors="0" skipped="0" time="3.120" timestamp="2026-12-13T08:31:20Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="ff1596638bbaf04418744a9aca8b00276c06047d0c805ff39801abf8f41d5f66" />
      <property name="system_fingerprint" value="83fd5e4189ce2b48c860fa33db20101fcfda63e084031b8d5d544207be42734f" />
    </properties>
    <testcase classname="pcbf_certify.inverted_pendulum" name="grid" time="0.384">
      <system-out>passed: no violation on 1000000 points (257026 in C); min c = 0.00361
figures: {"area_C": 3.229883973526281, "area_S": 4.197167785195964, "area_h": 4.178167432827053, "box": {"hi": [3.141592653589793, 1.0], "lo": [-3.141592653589793, -1.0]}, "cell_volume": 1.2566370614359173e-05, "clusters": [], "clusters_total": 0, "coverage": 0.9863309131656101, "evaluations": {"condition": 257026, "network": 332488, "outside_by_h": 667512}, "kernel_area": 3.270449682142285, "kernel_area_grid": 3.2746453856546283, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.003609909799435415, "non_finite": 0, "points": 1000000, "points_in_C": 257026, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [0.9330530181161691, 0.17700000000000005]}, {"x": [0.8890707209659112, 0.2230000000000001]}, {"x": [-0.9142034621946298, -0.20299999999999996]}, {"x": [0.8450884238156542, 0.2649999999999999]}, {"x": [0.9707521299592461, 0.131]}, {"x": [-0.8702211650443727, -0.245]}, {"x": [-0.9707521299592461, -0.14100000000000001]}, {"x": [-1.0147344271095031, -0.07899999999999996]}, {"x": [-0.8199556825869361, -0.29300000000000004]}, {"x": [-1.033583983031042, -0.03700000000000003]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="nlp" time="1.314">
      <system-out>passed: no counterexample from 100 starts (0 failed solves); best t* = 0.003002
figures: {"best_t": 0.003001906454943162, "best_x": [0.9156696836547213, 0.1959027902085096], "build_seconds": 0.06363934299952234, "candidates": 0, "failed_solves": 0, "margin": 0.0, "rechecked": 0, "return_statuses": {"Solve_Succeeded": 100}, "seconds_per_start": 0.012472087909991388, "seeded_starts": 24, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="proof" time="1.350">
      <system-out>passed: proved on C: c &gt;= 3.975e-06 (margin 0), 14918 boxes, rounding accounted
figures: {"boxes_evaluated": 14918, "boxes_per_second": 11051.807989551191, "c_lower_bound": 3.975273419318247e-06, "level": 0.0, "margin": 0.0, "max_depth": 12, "mean_value_form": true, "outside_boxes": 1957, "outside_volume": 9.2490832315444, "proved_boxes": 6014, "proved_volume": 3.3172873828147735, "state_volume": 12.566370614359172, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="edge" time="0.039">
      <system-out>passed: h_theta &lt; 0 on all 4 faces of X (ub -1.189e-10), 256 boxes
figures: {"boxes_evaluated": 256, "faces": [{"boxes": 64, "coordinate": "theta", "side": "lo", "status": "proved", "value": -3.141592653589793}, {"boxes": 64, "coordinate": "theta", "side": "hi", "status": "proved", "value": 3.141592653589793}, {"boxes": 64, "coordinate": "omega", "side": "lo", "status": "proved", "value": -1.0}, {"boxes": 64, "coordinate": "omega", "side": "hi", "status": "proved", "value": 1.0}], "h_theta_upper_bound": -1.1886196457394037e-10, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
  </testsuite>
</testsuites>