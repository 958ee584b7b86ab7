<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="4" failures="0" errors="0" skipped="0" time="3.778">
  <testsuite name="pcbf-certify inverted_pendulum" tests="4" failures="0" errors="0" skipped="0" time="3.778" timestamp="2026-12-13T06:56:43Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="4db0912436127f29772b11b830c1c9eaf8765404b7a3f8cbae1a6c056e6c16cc" />
      <property name="system_fingerprint" value="83fd5e4189ce2b48c860fa33db20101fcfda63e084031b8d5d544207be42734f" />
    </properties>
    <testcase classname="pcbf_certify.inverted_pendulum" name="grid" time="2.032">
      <system-out>passed: no violation on 1000000 points (233007 in C); min c = 0.001326
figures: {"area_C": 2.9280523177399878, "area_S": 4.197167785195964, "area_h": 4.178167432827053, "box": {"hi": [3.141592653589793, 1.0], "lo": [-3.141592653589793, -1.0]}, "cell_volume": 1.2566370614359173e-05, "clusters": [], "clusters_total": 0, "coverage": 0.8941585951770611, "kernel_area": 3.270449682142285, "kernel_area_grid": 3.2746453856546283, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.0013255239887476622, "non_finite": 0, "points": 1000000, "points_in_C": 233007, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [0.9707521299592461, 0.125]}, {"x": [-0.9079202768874506, -0.20899999999999996]}, {"x": [-0.6754424205218053, -0.42100000000000004]}, {"x": [0.6063273821428301, 0.4570000000000001]}, {"x": [-0.7319910882864216, -0.371]}, {"x": [-0.9707521299592461, -0.14100000000000001]}, {"x": [-0.838805238508475, -0.275]}, {"x": [0.9330530181161691, 0.17100000000000004]}, {"x": [0.9958848711879646, 0.08499999999999996]}, {"x": [-0.775973385436679, -0.33099999999999996]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="nlp" time="0.789">
      <system-out>passed: no counterexample from 100 starts (1 failed solves); best t* = 0.0009481
figures: {"best_t": 0.0009481004500071935, "best_x": [0.9685986058295655, 0.12831727367957277], "build_seconds": 0.06297308299963333, "candidates": 0, "failed_solves": 1, "margin": 0.0, "rechecked": 0, "return_statuses": {"Infeasible_Problem_Detected": 1, "Solve_Succeeded": 99}, "seconds_per_start": 0.007220671029999721, "seeded_starts": 23, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="proof" time="0.888">
      <system-out>passed: proved on C: c &gt;= 2.589e-07 (margin 0), 9944 boxes, rounding accounted
figures: {"boxes_evaluated": 9944, "boxes_per_second": 11194.752092953418, "c_lower_bound": 2.588675663967032e-07, "level": 0.0, "margin": 0.0, "max_depth": 12, "mean_value_form": true, "outside_boxes": 1732, "outside_volume": 9.403508957618598, "proved_boxes": 3752, "proved_volume": 3.1628616567405747, "state_volume": 12.566370614359172, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="edge" time="0.039">
      <system-out>passed: h_theta &lt; 0 on all 4 faces of X (ub -1.215e-06), 256 boxes
figures: {"boxes_evaluated": 256, "faces": [{"boxes": 64, "coordinate": "theta", "side": "lo", "status": "proved", "value": -3.141592653589793}, {"boxes": 64, "coordinate": "theta", "side": "hi", "status": "proved", "value": 3.141592653589793}, {"boxes": 64, "coordinate": "omega", "side": "lo", "status": "proved", "value": -1.0}, {"boxes": 64, "coordinate": "omega", "side": "hi", "status": "proved", "value": 1.0}], "h_theta_upper_bound": -1.215026801174524e-06, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
  </testsuite>
</testsuites>