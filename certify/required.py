"""Does C contain the system's required states?  The check ``required``.

A system may name states its safe set must protect (``ControlAffineSystem.required``: boxes of X, some of lower
dimension, such as the quadrotor's hovering start region and goal).  A certificate whose C leaves one of them out
protects the wrong states, and a CI gate must fail on it as on an empty C: the verdict is then ``vacuous``
(certify.run.decide_verdict).

* **passed**: every required box is covered by boxes on which a rigorous interval lower bound of h_theta is >= 0
  (``certify.interval.barrier_bounds`` with ``condition=False``, outward rounding, the linear bounds where the
  barrier has them), by branch-and-bound along the box's own free axes;
* **failed**: a box centre with h_theta < 0, re-checked with the barrier's own float64 evaluation (the point
  is stated; it is not a counterexample of the condition, so it never refutes the claim);
* **inconclusive**: the budget ended first (the undecided boxes are listed).

Without required states the check does not run and nothing changes.
"""

from __future__ import annotations

import time

import numpy as np

from certify.interval import barrier_bounds, has_second_order
from certify.prove import error_result
from certify.results import CheckResult, Counterexample
from certify.search import Budget, Decision, Region, box_list, branch_and_bound, stack_boxes
from pcbf_verify.graph import UnsupportedOperation

REQUIRED_SECONDS = 60.0  # pcbf-certify gives the check its proof budget, at most this long
REQUIRED_BUDGET = Budget(max_boxes=200_000, max_seconds=30.0, batch=4096)


def decide_required(barrier, mean_value: bool):
    """The decision function: lb(h_theta) >= 0 on the box proves it inside C; a centre outside C (re-checked in
    float64) stops the search, carried as a Counterexample whose ``c`` is NaN (prove_required reads it; it never
    joins the check's counterexamples of the condition)."""

    def decide(lo: np.ndarray, hi: np.ndarray) -> Decision:
        bb = barrier_bounds(barrier, lo, hi, mean_value=mean_value, condition=False)
        bound = bb.h_theta.lo.copy()
        rest = np.flatnonzero(bound < 0)
        lin = barrier.linear_bounds(lo[rest], hi[rest]) if len(rest) else None
        if lin is not None:
            bound[rest] = np.maximum(bound[rest], lin.h_theta.lo)
        proved = bound >= 0
        outside = []
        suspect = ~proved & (bb.mid_h_theta.hi < 0)
        if suspect.any():
            pts = bb.mid[suspect]
            values = barrier.evaluate(pts)["h_theta"]
            outside = [Counterexample(x=[float(v) for v in p], h_theta=float(v), c=float("nan"), source="required",
                                      rechecked=True) for p, v in zip(pts, values) if v < 0][:5]
        return Decision(proved=proved, outside=np.zeros_like(proved), bound=bound, counterexamples=outside)

    return decide


def prove_required(barrier, budget: Budget | None = None) -> CheckResult:
    """Return the check ``required`` (see the module docstring); one budget is shared by all required boxes."""
    budget = budget or REQUIRED_BUDGET
    system = barrier.system
    start = time.perf_counter()
    lo_all, hi_all = system.required_boxes()
    records, undecided, evaluated, worst = [], [], 0, None
    try:
        decide = decide_required(barrier, has_second_order(barrier))
        for k, (lo, hi) in enumerate(zip(lo_all, hi_all)):
            left = Budget(max(budget.max_boxes - evaluated, 1),
                          max(float(budget.max_seconds) - (time.perf_counter() - start), 1e-3), budget.batch)
            search = branch_and_bound(decide, Region.of(lo, hi, hi > lo, initial_target=64), left, None, f"required {k}")
            evaluated += search.evaluated
            und = stack_boxes(search.undecided, system.n)
            undecided.append(und)
            bounds = np.concatenate(search.bounds) if search.bounds else np.zeros(0)
            state = "failed" if search.counterexamples else ("undecided" if len(und) else "proved")
            records.append({"box": k, "lo": lo.tolist(), "hi": hi.tolist(), "status": state, "boxes": int(search.evaluated),
                            "h_theta_lower_bound": float(bounds.min()) if state == "proved" and len(bounds) else None})
            if search.counterexamples:
                w = min(search.counterexamples, key=lambda c: c.h_theta)
                worst = {"box": k, "x": list(w.x), "h_theta": float(w.h_theta)}
                break
    except UnsupportedOperation as exc:
        return error_result("required", exc, time.perf_counter() - start)
    seconds = time.perf_counter() - start
    und = stack_boxes(undecided, system.n)
    figures = {"boxes": records, "required_boxes": len(lo_all), "boxes_evaluated": int(evaluated),
               "undecided_boxes": int(len(und)), "undecided": box_list(und), "outside_point": worst}
    if worst is not None:
        return CheckResult("required", "failed",
                           f"required box {worst['box']} is not inside C: h_theta = {worst['h_theta']:.4g} at "
                           f"{np.round(worst['x'], 4).tolist()} (re-checked in float64)", seconds, figures)
    if len(und):
        return CheckResult("required", "inconclusive",
                           f"{len(und)} boxes of the required states left undecided after {evaluated} boxes "
                           f"({seconds:.1f} s)", seconds, figures)
    return CheckResult("required", "passed",
                       f"every required box ({len(lo_all)}) lies inside C: lb(h_theta) >= 0 on {evaluated} boxes "
                       "(interval bounds, rounding accounted for)", seconds, figures)


def vacuous_reason(cert: dict) -> str:
    """Why a verdict is vacuous: the emptiness check's summary, or the required states' when C is shown non-empty."""
    emptiness, required = cert.get("emptiness") or {}, cert.get("required") or {}
    if emptiness.get("status") == "passed" and required and required.get("status") != "passed":
        return f"C is not shown to contain the system's required states: {required.get('summary', '')}"
    return emptiness.get("summary", "C is empty")
