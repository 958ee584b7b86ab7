<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="4" failures="0" errors="0" skipped="0" time="3.198">
  <testsuite name="pcbf-certify inverted_pendulum" tests="4" failures="0" errors="0" skipped="0" time="3.198" timestamp="2026-12-13T10:59:05Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="e3f7569d448d05e0a615ae14e5075c57ce824f5c119c6e56fa4afa5e7358b9c1" />
      <property name="system_fingerprint" value="83fd5e4189ce2b48c860fa33db20101fcfda63e084031b8d5d544207be42734f" />
    </properties>
    <testcase classname="pcbf_certify.inverted_pendulum" name="grid" time="0.366">
      <system-out>passed: no violation on 1000000 points (256570 in C); min c = 0.00154
figures: {"area_C": 3.224153708526133, "area_S": 4.197167785195964, "area_h": 4.178167432827053, "box": {"hi": [3.141592653589793, 1.0], "lo": [-3.141592653589793, -1.0]}, "cell_volume": 1.2566370614359173e-05, "clusters": [], "clusters_total": 0, "coverage": 0.9845810244523923, "evaluations": {"condition": 256570, "network": 332488, "outside_by_h": 667512}, "kernel_area": 3.270449682142285, "kernel_area_grid": 3.2746453856546283, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.0015397994593938924, "non_finite": 0, "points": 1000000, "points_in_C": 256570, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [0.8953539062730913, 0.21700000000000008]}, {"x": [0.8073893119725768, 0.30099999999999993]}, {"x": [0.8513716091228343, 0.2589999999999999]}, {"x": [0.9330530181161691, 0.17700000000000005]}, {"x": [-1.0273007977238624, -0.05700000000000005]}, {"x": [0.9707521299592461, 0.133]}, {"x": [-1.0021680564951443, -0.10099999999999998]}, {"x": [0.7634070148223198, 0.34099999999999997]}, {"x": [-0.9644689446520669, -0.14900000000000002]}, {"x": [-1.0398671683382217, -0.017000000000000015]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="nlp" time="1.383">
      <system-out>passed: no counterexample from 100 starts (0 failed solves); best t* = 0.0005409
figures: {"best_t": 0.0005408515517615284, "best_x": [0.8606240953159209, 0.2512151274275575], "build_seconds": 0.06540650700117112, "candidates": 0, "failed_solves": 0, "margin": 0.0, "rechecked": 0, "return_statuses": {"Solve_Succeeded": 100}, "seconds_per_start": 0.01313988222998887, "seeded_starts": 22, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="proof" time="1.376">
      <system-out>passed: proved on C: c &gt;= 4.92e-08 (margin 0), 14350 boxes, rounding accounted
figures: {"boxes_evaluated": 14350, "boxes_per_second": 10431.467234591539, "c_lower_bound": 4.920043020369655e-08, "level": 0.0, "margin": 0.0, "max_depth": 16, "mean_value_form": true, "outside_boxes": 1966, "outside_volume": 9.254399920571553, "proved_boxes": 5721, "proved_volume": 3.31197069378762, "state_volume": 12.566370614359172, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="edge" time="0.046">
      <system-out>passed: h_theta &lt; 0 on all 4 faces of X (ub -1.189e-10), 256 boxes
figures: {"boxes_evaluated": 256, "faces": [{"boxes": 64, "coordinate": "theta", "side": "lo", "status": "proved", "value": -3.141592653589793}, {"boxes": 64, "coordinate": "theta", "side": "hi", "status": "proved", "value": 3.141592653589793}, {"boxes": 64, "coordinate": "omega", "side": "lo", "status": "proved", "value": -1.0}, {"boxes": 64, "coordinate": "omega", "side": "hi", "status": "proved", "value": 1.0}], "h_theta_upper_bound": -1.1886197567617057e-10, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
  </testsuite>
</testsuites>