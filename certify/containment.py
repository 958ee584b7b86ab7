"""C inside S: for every x in X with h_theta(x) >= 0, h(x) >= 0 -- proved, for barriers not below h by construction.

A neural barrier h - MLP^2 is below h, so its set lies in {h >= 0} (and so in S) by construction.  A
polynomial barrier from SOS synthesis is not: the SOS containment constraint holds only to the solver's
tolerance.  This branch-and-bound over the proof box (certify.prove.proof_box) decides each box with the
same enclosures as the proof (natural and mean-value forms): outside C where ub(h_theta) < 0, inside
{h >= 0} where lb(h) >= 0.  A box centre with h_theta >= 0 and h < 0 in float64 is a witness that C
leaves S: the check fails.  The superlevel set of the system's h lies inside S (docs/systems.md), so a
passed check puts C inside S.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from certify.interval import barrier_bounds, has_second_order
from certify.prove import MAX_PROOF_DIM, check_args, error_result, proof_box, skipped_result
from certify.results import CheckResult, Counterexample
from certify.search import Budget, Decision, Region, box_list, branch_and_bound, stack_boxes
from pcbf_verify.barrier import AnalyticBarrier
from pcbf_verify.graph import UnsupportedOperation

CONTAINMENT_BUDGET = Budget(max_boxes=2_000_000, max_seconds=60.0, batch=4096)


def decide_containment(barrier, safe):
    """The decision function: a box is outside C (ub h_theta < 0) or inside {h >= 0} (lb h >= 0), else split."""
    mv_b, mv_h = has_second_order(barrier), has_second_order(safe)

    def decide(lo: np.ndarray, hi: np.ndarray) -> Decision:
        outside = barrier_bounds(barrier, lo, hi, mean_value=mv_b, condition=False).h_theta.hi < 0
        proved = np.zeros(len(lo), dtype=bool)
        rest = np.flatnonzero(~outside)
        bound = np.full(len(lo), np.nan)
        cex: list[Counterexample] = []
        if len(rest):
            lower = barrier_bounds(safe, lo[rest], hi[rest], mean_value=mv_h, condition=False).h_theta.lo
            proved[rest] = lower >= 0
            bound[rest] = lower
            undecided = rest[lower < 0]
            if len(undecided):
                mid = 0.5 * (lo[undecided] + hi[undecided])
                ev = barrier.evaluate(mid)
                bad = (ev["h_theta"] >= 0) & (ev["h"] < 0)
                cex = [Counterexample(x=list(map(float, p)), h_theta=float(b), c=float(c), source="containment",
                                      rechecked=True)
                       for p, b, c in zip(mid[bad][:5], ev["h_theta"][bad][:5], ev["c"][bad][:5])]
        return Decision(proved=proved, outside=outside, bound=bound, counterexamples=cex)

    return decide


def prove_inside_safe_set(barrier, budget: Budget | None = None, progress=None, **overrides) -> CheckResult:
    """Return the containment check: h >= 0 wherever h_theta >= 0 in X.

    passed: every box is outside C or inside {h >= 0}; failed: a point of C with h < 0 (float64,
    listed in the figures as ``witness``; it is not a counterexample of the condition); inconclusive
    at the budget (``max_boxes``, ``max_seconds``, ``batch`` as keyword overrides).
    """
    budget = replace(budget or CONTAINMENT_BUDGET, **overrides)
    check_args(barrier, budget)
    system = barrier.system
    if system.n > MAX_PROOF_DIM:
        return skipped_result("containment", barrier, "containment proof")
    start = time.perf_counter()
    try:
        safe = AnalyticBarrier(system, system.h, barrier.alpha, name="h")
        lo, hi = proof_box(system)
        s = branch_and_bound(decide_containment(barrier, safe), Region.of(lo, hi), budget, progress, "containment")
    except UnsupportedOperation as exc:
        return error_result("containment", exc, time.perf_counter() - start)
    seconds = time.perf_counter() - start
    undecided = stack_boxes(s.undecided, system.n)
    figures = {"boxes_evaluated": int(s.evaluated), "undecided_boxes": int(len(undecided)),
               "stopped_by": s.stopped_by or None, "undecided": box_list(undecided), "witness": None}
    if s.counterexamples:
        w = s.counterexamples[0]
        ev = barrier.evaluate(np.array([w.x]))
        figures["witness"] = {"x": w.x, "h_theta": w.h_theta, "h": float(ev["h"][0])}
        return CheckResult("containment", "failed", f"h_theta = {w.h_theta:.3g} >= 0 but h = {figures['witness']['h']:.3g} "
                           f"< 0 at x = {np.round(w.x, 6).tolist()}: C leaves S", seconds, figures)
    if len(undecided):
        return CheckResult("containment", "inconclusive", f"C inside {{h >= 0}} not proved: {len(undecided)} boxes "
                           f"undecided after {s.evaluated} ({s.stopped_by})", seconds, figures)
    return CheckResult("containment", "passed", f"C inside {{h >= 0}} (so inside S) proved by interval "
                       f"branch-and-bound over {s.evaluated} boxes", seconds, figures)
