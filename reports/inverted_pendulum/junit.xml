<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="5" failures="0" errors="0" skipped="0" time="5.284">
  <testsuite name="pcbf-certify inverted_pendulum" tests="5" failures="0" errors="0" skipped="0" time="5.284" timestamp="2026-12-24T09:51:42Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="1797b28886a86ad54bb76adde8c17818ce4b9fa56058fed11045489dcbe2aa3a" />
      <property name="system_fingerprint" value="83fd5e4189ce2b48c860fa33db20101fcfda63e084031b8d5d544207be42734f" />
    </properties>
    <testcase classname="pcbf_certify.inverted_pendulum" name="grid" time="0.243">
      <system-out>passed: no violation on 1000000 points (256570 in C); min c = 0.00154
figures: {"area_C": 3.224153708526133, "area_S": 4.197167785195964, "area_h": 4.178167432827053, "box": {"hi": [3.141592653589793, 1.0], "lo": [-3.141592653589793, -1.0]}, "cell_volume": 1.2566370614359173e-05, "clusters": [], "clusters_total": 0, "coverage": 0.9845810244523923, "evaluations": {"condition": 256570, "network": 332488, "outside_by_h": 667512}, "kernel_area": 3.270449682142285, "kernel_area_grid": 3.2746453856546283, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.0015397994593938924, "non_finite": 0, "points": 1000000, "points_in_C": 256570, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [0.8953539062730913, 0.21700000000000008]}, {"x": [0.8073893119725768, 0.30099999999999993]}, {"x": [0.8513716091228343, 0.2589999999999999]}, {"x": [0.9330530181161691, 0.17700000000000005]}, {"x": [-1.0273007977238624, -0.05700000000000005]}, {"x": [0.9707521299592461, 0.133]}, {"x": [-1.0021680564951443, -0.10099999999999998]}, {"x": [0.7634070148223198, 0.34099999999999997]}, {"x": [-0.9644689446520669, -0.14900000000000002]}, {"x": [-1.0398671683382217, -0.017000000000000015]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="nlp" time="0.565">
      <system-out>passed: no counterexample from 100 starts (0 failed solves); best t* = 0.0005409
figures: {"best_t": 0.0005408515517615284, "best_x": [0.8606240953159209, 0.2512151274275575], "build_seconds": 0.03389619199879235, "candidates": 0, "failed_solves": 0, "margin": 0.0, "rechecked": 0, "return_statuses": {"Solve_Succeeded": 100}, "seconds_per_start": 0.005288758609967772, "seeded_starts": 22, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="proof" time="4.343">
      <system-out>passed: proved on C: c &gt;= 3.19e-08 (margin 0), 2588 boxes, rounding accounted
figures: {"boxes_evaluated": 2588, "boxes_per_second": 595.9599840902341, "c_lower_bound": 3.189813225156715e-08, "hessian_mean_value": false, "level": 0.0, "linear_bounds": true, "margin": 0.0, "max_depth": 8, "mean_value_form": true, "outside_boxes": 1006, "outside_volume": 9.229916714770614, "proved_boxes": 1982, "proved_volume": 3.3364538995885584, "second_order_form": true, "split_rule": "gap", "state_volume": 12.566370614359172, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="edge" time="0.012">
      <system-out>passed: h_theta &lt; 0 on all 4 faces of X (ub -1.189e-10), 256 boxes
figures: {"boxes_evaluated": 256, "faces": [{"boxes": 64, "coordinate": "theta", "side": "lo", "status": "proved", "value": -3.141592653589793}, {"boxes": 64, "coordinate": "theta", "side": "hi", "status": "proved", "value": 3.141592653589793}, {"boxes": 64, "coordinate": "omega", "side": "lo", "status": "proved", "value": -1.0}, {"boxes": 64, "coordinate": "omega", "side": "hi", "status": "proved", "value": 1.0}], "h_theta_upper_bound": -1.1886197567617057e-10, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.inverted_pendulum" name="emptiness" time="0.084">
      <system-out>passed: C is non-empty: 94 re-checked point(s) with h_theta &gt;= 0 (best h_theta = 0.9306 from grid); vol(C) ~ 3.224 (25.66% of X, grid)
figures: {"h_theta_upper_bound": null, "interval": null, "ipopt": null, "max_h_theta_at": [0.003141592653590042, -0.0010000000000000009], "max_h_theta_found": 0.930618144089788, "max_h_theta_source": "grid", "min_volume": 0.0, "min_volume_unit": "fraction of vol(X)", "nonempty": true, "points_by_source": {"grid": 30, "monte_carlo": 64, "nlp": 0}, "points_found": 94, "proved_empty": false, "reason": "nonempty", "state_volume": 12.566370614359172, "volume": {"basis": "grid", "confidence": null, "fraction": 0.25657, "interval": null, "method": "cell centres of a 1000 x 1000 grid over [-3.14159, 3.14159] x [-1, 1]: points of C times the cell volume", "points": 1000000, "points_in_C": 256570, "volume": 3.224153708526133}, "volume_estimates": [{"basis": "grid", "confidence": null, "fraction": 0.25657, "interval": null, "method": "cell centres of a 1000 x 1000 grid over [-3.14159, 3.14159] x [-1, 1]: points of C times the cell volume", "points": 1000000, "points_in_C": 256570, "volume": 3.224153708526133}, {"basis": "monte_carlo", "confidence": 0.999999, "fraction": 0.2565333333333333, "interval": [0.25434589096698196, 0.25869147476042775], "method": "100000 i.i.d. uniform points of the box [-1.0472, 1.0472] x [-1, 1] (which holds C), h_theta in float64; Clopper-Pearson interval", "points": 100000, "points_in_C": 76960, "volume": 3.223692941603606}], "witnesses": [{"h_theta": 0.930618144089788, "source": "grid", "x": [0.003141592653590042, -0.0010000000000000009]}, {"h_theta": 0.9306171262704515, "source": "grid", "x": [-0.003141592653590042, -0.0010000000000000009]}, {"h_theta": 0.930616066159574, "source": "grid", "x": [0.003141592653590042, 0.0009999999999998899]}, {"h_theta": 0.930615028800464, "source": "grid", "x": [-0.003141592653590042, 0.0009999999999998899]}, {"h_theta": 0.9305953618639858, "source": "monte_carlo", "x": [-0.002953826013354366, -0.0025940182702641756]}]}</system-out>
    </testcase>
  </testsuite>
</testsuites>