<?xml version='1.0' encoding='utf-8'?>
<testsuites name="pcbf-certify" tests="5" failures="0" errors="0" skipped="0" time="38.268">
  <testsuite name="pcbf-certify examples.user_systems:lane_keeping" tests="5" failures="0" errors="0" skipped="0" time="38.268" timestamp="2026-12-24T21:05:38Z">
    <properties>
      <property name="verdict" value="certified" />
      <property name="level" value="sound" />
      <property name="exit_code" value="0" />
      <property name="margin" value="0.0" />
      <property name="model_sha256" value="b584a7c96d3179ab2ab30974d2357466f9aee807b111705fe156442b85fdbbcf" />
      <property name="system_fingerprint" value="5dd1986c1376380fd6e33d93151b630128b7fdc23eb61f881cba0405fb99bb8a" />
    </properties>
    <testcase classname="pcbf_certify.lane_keeping" name="grid" time="1.085">
      <system-out>passed: no violation on 1000000 points (628764 in C); min c = 0.001925
figures: {"area_C": 9.876601816208664, "area_S": 12.566370614359174, "area_h": 12.566370614359174, "box": {"hi": [1.25, 3.141592653589793], "lo": [-1.25, -3.141592653589793]}, "cell_volume": 1.5707963267948967e-05, "clusters": [], "clusters_total": 0, "coverage": 0.9604670630144018, "evaluations": {"condition": 628764, "network": 800000, "outside_by_h": 200000}, "kernel_area": 10.283185307179586, "kernel_area_grid": 10.283123905583183, "layout": "grid", "leak": 0.0, "margin": 0.0, "min_margin": 0.0019249559757919532, "non_finite": 0, "points": 1000000, "points_in_C": 628764, "rechecked": 0, "resolution": [1000, 1000], "violation_fraction": 0.0, "violations": 0, "worst_points": [{"x": [0.54375, 2.177123708937726]}, {"x": [0.4637500000000001, 2.082875929330033]}, {"x": [0.6637500000000001, 0.8136724972797564]}, {"x": [0.59375, 2.2399555620095226]}, {"x": [0.71625, 0.7382742735936016]}, {"x": [-0.63375, -0.8513716091228343]}, {"x": [0.6112500000000001, 0.882787535658732]}, {"x": [-0.58375, -0.9142034621946298]}, {"x": [-0.92125, -0.34243359924128747]}, {"x": [-0.68875, -0.775973385436679]}]}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.lane_keeping" name="nlp" time="1.354">
      <system-out>passed: no counterexample from 100 starts (0 failed solves); best t* = 0.001367
figures: {"best_t": 0.0013666366271463811, "best_x": [0.5185310414631764, 2.146725634775793], "build_seconds": 0.12174189099459909, "candidates": 0, "failed_solves": 0, "margin": 0.0, "rechecked": 0, "return_statuses": {"Solve_Succeeded": 100}, "seconds_per_start": 0.012284205739997561, "seeded_starts": 19, "starts": 100}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.lane_keeping" name="proof" time="35.489">
      <system-out>passed: proved on C: c &gt;= 6.296e-07 (margin 0), 7344 boxes, rounding accounted
figures: {"boxes_evaluated": 7344, "boxes_per_second": 206.94020423740767, "c_lower_bound": 6.295562403738942e-07, "hessian_mean_value": false, "level": 0.0, "linear_bounds": true, "margin": 0.0, "max_depth": 7, "mean_value_form": true, "outside_boxes": 1054, "outside_volume": 5.466717205000193, "proved_boxes": 7980, "proved_volume": 10.241246062948782, "second_order_form": true, "split_rule": "gap", "state_volume": 15.70796326794898, "stopped_by": "done", "undecided": [], "undecided_boxes": 0, "undecided_volume": 0.0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.lane_keeping" name="edge" time="0.024">
      <system-out>passed: h_theta &lt; 0 on all 2 faces of X (ub -0.25), 128 boxes
figures: {"boxes_evaluated": 128, "faces": [{"boxes": 64, "coordinate": "y", "side": "lo", "status": "proved", "value": -1.25}, {"boxes": 64, "coordinate": "y", "side": "hi", "status": "proved", "value": 1.25}], "h_theta_upper_bound": -0.2499999999999993, "level": 0.0, "undecided": [], "undecided_boxes": 0}</system-out>
    </testcase>
    <testcase classname="pcbf_certify.lane_keeping" name="emptiness" time="0.278">
      <system-out>passed: C is non-empty: 91 re-checked point(s) with h_theta &gt;= 0 (best h_theta = 0.9653 from monte_carlo); vol(C) ~ 9.877 (62.88% of X, grid)
figures: {"h_theta_upper_bound": null, "interval": null, "ipopt": null, "max_h_theta_at": [-0.00025886539288610955, -2.478968776942569], "max_h_theta_found": 0.9653279486594805, "max_h_theta_source": "monte_carlo", "min_volume": 0.0, "min_volume_unit": "fraction of vol(X)", "nonempty": true, "points_by_source": {"grid": 27, "monte_carlo": 64, "nlp": 0}, "points_found": 91, "proved_empty": false, "reason": "nonempty", "state_volume": 15.707963267948966, "volume": {"basis": "grid", "confidence": null, "fraction": 0.6287640000000001, "interval": null, "method": "cell centres of a 1000 x 1000 grid over [-1.25, 1.25] x [-3.14159, 3.14159]: points of C times the cell volume", "points": 1000000, "points_in_C": 628764, "volume": 9.876601816208664}, "volume_estimates": [{"basis": "grid", "confidence": null, "fraction": 0.6287640000000001, "interval": null, "method": "cell centres of a 1000 x 1000 grid over [-1.25, 1.25] x [-3.14159, 3.14159]: points of C times the cell volume", "points": 1000000, "points_in_C": 628764, "volume": 9.876601816208664}, {"basis": "monte_carlo", "confidence": 0.999999, "fraction": 0.629912, "interval": [0.62480749121885, 0.634941543804923], "method": "100000 i.i.d. uniform points of the box [-1, 1] x [-3.14159, 3.14159] (which holds C), h_theta in float64; Clopper-Pearson interval", "points": 100000, "points_in_C": 78739, "volume": 9.89463455804027}], "witnesses": [{"h_theta": 0.9653279486594805, "source": "monte_carlo", "x": [-0.00025886539288610955, -2.478968776942569]}, {"h_theta": 0.965327008294075, "source": "grid", "x": [-0.0012499999999999734, 2.3216369710028566]}, {"h_theta": 0.9653270041375026, "source": "grid", "x": [-0.0012499999999999734, 0.17278759594743853]}, {"h_theta": 0.9653269974082714, "source": "grid", "x": [-0.0012499999999999734, -0.8136724972797564]}, {"h_theta": 0.9653269959692231, "source": "grid", "x": [0.0012499999999999734, 0.8953539062730913]}]}</system-out>
    </testcase>
  </testsuite>
</testsuites>