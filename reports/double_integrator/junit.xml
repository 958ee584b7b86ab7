<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="5" failures="0" errors="0" skipped="0" time="4.927">
  <testsuite name="pcbf-certify double_integrator" tests="5" failures="0" errors="0" skipped="0" time="4.927" timestamp="2026-12-24T09:51:25Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="71d29afa696cf3cfdc027f35fba85827c4e789be520ce551d0565b2ed2e4443d" />
      <property name="system_fingerprint" value="8e674085a94443e0609402c21a5d897e34cd27ac3ea17a870e37d1af0128302e" />
    </properties>
    <testcase classname="pcbf_certify.double_integrator" name="grid" time="0.273">
      <system-out>passed: no violation on 1000000 points (405459 in C); min c = 0.001756
figures: {"area_C": 58.386096, "area_S": 100.160064, "area_h": 99.704448, "box": {"hi": [6.0, 6.0], "lo": [-6.0, -6.0]}, "cell_volume": 0.000144, "clusters": [], "clusters_total": 0, "coverage": 0.9785800827351847, "evaluations": {"condition": 405459, "network": 692392, "outside_by_h": 307608}, "kernel_area": 59.62847939999439, "kernel_area_grid": 59.664096, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.0017563282327925367, "non_finite": 0, "points": 1000000, "points_in_C": 405459, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [2.5980000000000008, 2.1419999999999995]}, {"x": [-0.12600000000000033, 3.162000000000001]}, {"x": [0.20999999999999996, 3.0540000000000003]}, {"x": [3.678000000000001, 1.5659999999999998]}, {"x": [0.5700000000000003, 2.9339999999999993]}, {"x": [-2.61, -2.142]}, {"x": [-0.5940000000000003, 3.305999999999999]}, {"x": [4.83, 0.46199999999999974]}, {"x": [-4.002, -1.362]}, {"x": [3.942, 1.3860000000000001]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="nlp" time="0.370">
      <system-out>passed: no counterexample from 100 starts (0 failed solves); best t* = 0.000557
figures: {"best_t": 0.0005569733182545037, "best_x": [2.5687945712363303, 2.1562529199792984], "build_seconds": 0.037072761999297654, "candidates": 0, "failed_solves": 0, "margin": 0.0, "rechecked": 0, "return_statuses": {"Solve_Succeeded": 100}, "seconds_per_start": 0.0033015778200206113, "seeded_starts": 44, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="proof" time="4.128">
      <system-out>passed: proved on C: c &gt;= 1.299e-06 (margin 0), 2390 boxes, rounding accounted
figures: {"boxes_evaluated": 2390, "boxes_per_second": 579.0283427232476, "c_lower_bound": 1.2992120227834061e-06, "hessian_mean_value": false, "level": 0.0, "linear_bounds": true, "margin": 0.0, "max_depth": 6, "mean_value_form": true, "outside_boxes": 954, "outside_volume": 82.57553818330052, "proved_boxes": 2167, "proved_volume": 61.42446181669948, "second_order_form": true, "split_rule": "gap", "state_volume": 144.0, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="edge" time="0.013">
      <system-out>passed: h_theta &lt; 0 on all 4 faces of X (ub -0.2), 256 boxes
figures: {"boxes_evaluated": 256, "faces": [{"boxes": 64, "coordinate": "p", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "p", "side": "hi", "status": "proved", "value": 6.0}, {"boxes": 64, "coordinate": "v", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "v", "side": "hi", "status": "proved", "value": 6.0}], "h_theta_upper_bound": -0.20000000003795645, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="emptiness" time="0.106">
      <system-out>passed: C is non-empty: 116 re-checked point(s) with h_theta &gt;= 0 (best h_theta = 0.9306 from grid); vol(C) ~ 58.39 (40.55% of X, grid)
figures: {"h_theta_upper_bound": null, "interval": null, "ipopt": null, "max_h_theta_at": [-0.006000000000000227, -0.006000000000000227], "max_h_theta_found": 0.9306472101282639, "max_h_theta_source": "grid", "min_volume": 0.0, "min_volume_unit": "fraction of vol(X)", "nonempty": true, "points_by_source": {"grid": 52, "monte_carlo": 64, "nlp": 0}, "points_found": 116, "proved_empty": false, "reason": "nonempty", "state_volume": 144.0, "volume": {"basis": "grid", "confidence": null, "fraction": 0.405459, "interval": null, "method": "cell centres of a 1000 x 1000 grid over [-6, 6] x [-6, 6]: points of C times the cell volume", "points": 1000000, "points_in_C": 405459, "volume": 58.386096}, "volume_estimates": [{"basis": "grid", "confidence": null, "fraction": 0.405459, "interval": null, "method": "cell centres of a 1000 x 1000 grid over [-6, 6] x [-6, 6]: points of C times the cell volume", "points": 1000000, "points_in_C": 405459, "volume": 58.386096}, {"basis": "monte_carlo", "confidence": 0.999999, "fraction": 0.40682638888888883, "interval": [0.40152217093332254, 0.41211117605753045], "method": "100000 i.i.d. uniform points of the box [-5, 5] x [-5, 5] (which holds C), h_theta in float64; Clopper-Pearson interval", "points": 100000, "points_in_C": 58583, "volume": 58.583}], "witnesses": [{"h_theta": 0.9306472101282639, "source": "grid", "x": [-0.006000000000000227, -0.006000000000000227]}, {"h_theta": 0.9306470570685001, "source": "grid", "x": [-0.006000000000000227, 0.006000000000000227]}, {"h_theta": 0.9306414083210138, "source": "grid", "x": [0.006000000000000227, -0.006000000000000227]}, {"h_theta": 0.9306412196649259, "source": "grid", "x": [0.006000000000000227, 0.006000000000000227]}, {"h_theta": 0.9305948136472653, "source": "grid", "x": [-0.017999999999999794, -0.006000000000000227]}]}</system-out>
    </testcase>
  </testsuite>
</testsuites>