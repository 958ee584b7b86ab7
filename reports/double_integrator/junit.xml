<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="5" failures="0" errors="0" skipped="0" time="9.479">
  <testsuite name="pcbf-certify double_integrator" tests="5" failures="0" errors="0" skipped="0" time="9.479" timestamp="2026-12-23T18:55:25Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="e89f282fd35faca74d59e58d5b318dec8f6d62497072eb3bd72c819340a2d7c6" />
      <property name="system_fingerprint" value="8e674085a94443e0609402c21a5d897e34cd27ac3ea17a870e37d1af0128302e" />
    </properties>
    <testcase classname="pcbf_certify.double_integrator" name="grid" time="0.415">
      <system-out>passed: no violation on 1000000 points (402172 in C); min c = 0.0002367
figures: {"area_C": 57.912768, "area_S": 100.160064, "area_h": 99.704448, "box": {"hi": [6.0, 6.0], "lo": [-6.0, -6.0]}, "cell_volume": 0.000144, "clusters": [], "clusters_total": 0, "coverage": 0.9706468694338384, "evaluations": {"condition": 402172, "network": 692392, "outside_by_h": 307608}, "kernel_area": 59.62847939999439, "kernel_area_grid": 59.664096, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.00023674703039205935, "non_finite": 0, "points": 1000000, "points_in_C": 402172, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [-0.041999999999999815, -3.09]}, {"x": [-2.49, -2.166]}, {"x": [0.22200000000000042, -3.174]}, {"x": [0.5700000000000003, -3.282]}, {"x": [-0.5819999999999999, -2.91]}, {"x": [-0.2939999999999996, -3.006]}, {"x": [1.0140000000000002, -3.414]}, {"x": [-3.57, -1.6020000000000003]}, {"x": [1.6020000000000003, -3.582]}, {"x": [1.266, -3.486]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="nlp" time="0.731">
      <system-out>passed: no counterexample from 100 starts (0 failed solves); best t* = 2.607e-06
figures: {"best_t": 2.6066140445817777e-06, "best_x": [-0.09154727087364746, -3.0740229753528765], "build_seconds": 0.04142541800138133, "candidates": 0, "failed_solves": 0, "margin": 0.0, "rechecked": 0, "return_statuses": {"Solve_Succeeded": 100}, "seconds_per_start": 0.006865771920001862, "seeded_starts": 47, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="proof" time="8.087">
      <system-out>passed: proved on C: c &gt;= 1.219e-08 (margin 0), 2398 boxes, rounding accounted
figures: {"boxes_evaluated": 2398, "boxes_per_second": 296.5135608949338, "c_lower_bound": 1.2188581332769853e-08, "hessian_mean_value": false, "level": 0.0, "linear_bounds": true, "margin": 0.0, "max_depth": 8, "mean_value_form": true, "outside_boxes": 970, "outside_volume": 83.14338001104773, "proved_boxes": 2248, "proved_volume": 60.856619988952275, "second_order_form": true, "split_rule": "gap", "state_volume": 144.0, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="edge" time="0.025">
      <system-out>passed: h_theta &lt; 0 on all 4 faces of X (ub -0.2), 256 boxes
figures: {"boxes_evaluated": 256, "faces": [{"boxes": 64, "coordinate": "p", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "p", "side": "hi", "status": "proved", "value": 6.0}, {"boxes": 64, "coordinate": "v", "side": "lo", "status": "proved", "value": -6.0}, {"boxes": 64, "coordinate": "v", "side": "hi", "status": "proved", "value": 6.0}], "h_theta_upper_bound": -0.20000000161209364, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.double_integrator" name="emptiness" time="0.158">
      <system-out>passed: C is non-empty: 119 re-checked point(s) with h_theta &gt;= 0 (best h_theta = 0.9307 from grid); vol(C) ~ 57.91 (40.22% of X, grid)
figures: {"h_theta_upper_bound": null, "interval": null, "ipopt": null, "max_h_theta_at": [-0.006000000000000227, -0.006000000000000227], "max_h_theta_found": 0.9306606175706923, "max_h_theta_source": "grid", "min_volume": 0.0, "min_volume_unit": "fraction of vol(X)", "nonempty": true, "points_by_source": {"grid": 55, "monte_carlo": 64, "nlp": 0}, "points_found": 119, "proved_empty": false, "reason": "nonempty", "state_volume": 144.0, "volume": {"basis": "grid", "confidence": null, "fraction": 0.402172, "interval": null, "method": "cell centres of a 1000 x 1000 grid over [-6, 6] x [-6, 6]: points of C times the cell volume", "points": 1000000, "points_in_C": 402172, "volume": 57.912768}, "volume_estimates": [{"basis": "grid", "confidence": null, "fraction": 0.402172, "interval": null, "method": "cell centres of a 1000 x 1000 grid over [-6, 6] x [-6, 6]: points of C times the cell volume", "points": 1000000, "points_in_C": 402172, "volume": 57.912768}, {"basis": "monte_carlo", "confidence": 0.999999, "fraction": 0.4029583333333333, "interval": [0.3976446691521359, 0.40825382773505636], "method": "100000 i.i.d. uniform points of the box [-5, 5] x [-5, 5] (which holds C), h_theta in float64; Clopper-Pearson interval", "points": 100000, "points_in_C": 58026, "volume": 58.025999999999996}], "witnesses": [{"h_theta": 0.9306606175706923, "source": "grid", "x": [-0.006000000000000227, -0.006000000000000227]}, {"h_theta": 0.9306605163656411, "source": "grid", "x": [0.006000000000000227, -0.006000000000000227]}, {"h_theta": 0.9306575775874532, "source": "grid", "x": [-0.006000000000000227, 0.006000000000000227]}, {"h_theta": 0.9306574546114996, "source": "grid", "x": [0.006000000000000227, 0.006000000000000227]}, {"h_theta": 0.930605697577351, "source": "grid", "x": [-0.006000000000000227, -0.017999999999999794]}]}</system-out>
    </testcase>
  </testsuite>
</testsuites>