"""The edge half of the claim: h_theta < level on every face of X along the non-periodic coordinates.

Branch-and-bound over each face (a box of X with one coordinate fixed), with the same enclosures and
budget rules as the proof of the condition (certify.prove)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace

import numpy as np

from certify.interval import barrier_bounds, has_second_order
from certify.prove import MAX_PROOF_DIM, check_args, error_result, proof_box, skipped_result
from certify.results import CheckResult, Counterexample
from certify.search import Budget, Decision, Region, box_list, branch_and_bound, stack_boxes
from pcbf_verify.graph import UnsupportedOperation

EDGE_BUDGET = Budget(max_boxes=200_000, max_seconds=30.0, batch=4096)


def decide_edge(barrier, level: float, mean_value: bool):
    """Return the decision function of ``prove_edge``: h_theta < level on the (face) box, or a violation."""

    def decide(lo: np.ndarray, hi: np.ndarray) -> Decision:
        bb = barrier_bounds(barrier, lo, hi, mean_value=mean_value, condition=False)
        proved = bb.h_theta.hi < level
        bound = bb.h_theta.hi.copy()
        rest = np.flatnonzero(~proved)
        lin = barrier.linear_bounds(lo[rest], hi[rest]) if len(rest) else None
        if lin is not None:
            bound[rest] = np.minimum(bound[rest], lin.h_theta.hi)
            proved[rest] = bound[rest] < level
        cex: list[Counterexample] = []
        suspect = ~proved & (bb.mid_h_theta.lo >= level)
        if suspect.any():
            pts = bb.mid[suspect]
            ev = barrier.evaluate(pts)
            bad = ev["h_theta"] >= level
            cex = [
                Counterexample(x=list(map(float, p)), h_theta=float(h), c=float(c), source="proof", rechecked=True)
                for p, h, c in zip(pts[bad][:5], ev["h_theta"][bad][:5], ev["c"][bad][:5])
            ]
        return Decision(proved=proved, outside=np.zeros_like(proved), bound=bound, counterexamples=cex)

    return decide


@dataclass
class _Faces:
    """What the face-by-face search has found so far (one budget shared by all faces)."""

    evaluated: int = 0
    undecided: list = field(default_factory=list)
    counterexamples: list = field(default_factory=list)
    records: list = field(default_factory=list)
    max_ub: float = -np.inf


def _search_face(decide, system, i: int, side: str, budget: Budget, found: _Faces, progress) -> None:
    """Branch-and-bound over the face x_i = lo_i or hi_i of the proof box; the outcome joins ``found``."""
    lo, hi = proof_box(system)
    value = lo[i] if side == "lo" else hi[i]
    lo[i] = hi[i] = value
    free = np.ones(system.n, dtype=bool)
    free[i] = False
    name = system.state_names[i]
    if budget.max_seconds <= 0 or budget.max_boxes <= found.evaluated:
        found.records.append({"coordinate": name, "side": side, "status": "not reached"})
        found.undecided.append(np.stack([lo, hi])[None])
        return
    left = Budget(budget.max_boxes - found.evaluated, budget.max_seconds, budget.batch)
    s = branch_and_bound(decide, Region.of(lo, hi, free, initial_target=64), left, progress, f"edge {name}={side}")
    found.evaluated += s.evaluated
    und = stack_boxes(s.undecided, system.n)
    found.undecided.append(und)
    if s.bounds:
        found.max_ub = max(found.max_ub, float(np.concatenate(s.bounds).max()))
    state = "failed" if s.counterexamples else ("undecided" if len(und) else "proved")
    found.records.append({"coordinate": name, "side": side, "value": float(value), "status": state,
                          "boxes": s.evaluated})
    found.counterexamples = s.counterexamples


def prove_edge(
    barrier,
    level: float = 0.0,
    budget: Budget | None = None,
    progress: Callable[[float, str], None] | None = None,
    **overrides,
) -> CheckResult:
    """Return the edge check: h_theta < level on every face of X along non-periodic coordinates.

    passed: every face is covered by boxes with ub(h_theta) < level; failed: a face point
    with h_theta >= level (re-checked in float64); inconclusive at the budget.  ``budget``
    (or keyword ``overrides`` of its fields: max_boxes, max_seconds, batch) is shared by all faces.
    """
    unknown = sorted(set(overrides) - {f.name for f in fields(Budget)})
    if unknown:
        raise TypeError(f"unknown edge budget fields: {', '.join(unknown)}")
    budget = replace(budget or EDGE_BUDGET, **overrides)
    check_args(barrier, budget, level=level)
    system = barrier.system
    if system.n > MAX_PROOF_DIM:
        return skipped_result("edge", barrier, "edge proof")
    start = time.perf_counter()
    n = system.n
    wraps = barrier.not_periodic_state() if any(system.periodic) else None
    if wraps is not None:
        # The faces along a periodic state are skipped below only because h_theta is the same on both of them.
        return CheckResult("edge", "error", f"edge proof could not run: h_theta is not provably 2 pi periodic in the "
                           f"periodic state '{wraps}', so its faces cannot be skipped", time.perf_counter() - start)
    faces = [(i, side) for i in range(n) if not system.periodic[i] for side in ("lo", "hi")]
    found = _Faces()
    try:
        decide = decide_edge(barrier, float(level), has_second_order(barrier))
        for face, (i, side) in enumerate(faces):
            sub_progress = None
            if progress is not None:
                sub_progress = lambda frac, text, f=face: progress((f + frac) / len(faces), text)  # noqa: E731
            left = replace(budget, max_seconds=float(budget.max_seconds) - (time.perf_counter() - start))
            _search_face(decide, system, i, side, left, found, sub_progress)
            if found.counterexamples:
                break
    except UnsupportedOperation as exc:
        return error_result("edge", exc, time.perf_counter() - start)
    seconds = time.perf_counter() - start
    undecided = stack_boxes(found.undecided, n)
    figures = {
        "level": float(level),
        "faces": found.records,
        "boxes_evaluated": int(found.evaluated),
        "undecided_boxes": int(len(undecided)),
        "h_theta_upper_bound": float(found.max_ub) if np.isfinite(found.max_ub) else None,
        "undecided": box_list(undecided),
    }
    if not faces:
        return CheckResult("edge", "passed", "every coordinate is periodic: X has no edge", seconds, figures)
    cex = found.counterexamples
    if cex:
        status = "failed"
        summary = f"h_theta = {cex[0].h_theta:.3g} >= {level:g} on the edge of X at x = {np.round(cex[0].x, 6).tolist()}: C reaches the edge"
    elif len(undecided):
        status = "inconclusive"
        summary = f"{len(undecided)} edge boxes undecided after {found.evaluated} boxes"
    else:
        status = "passed"
        summary = f"h_theta < {level:g} on all {len(faces)} faces of X (ub {found.max_ub:.4g}), {found.evaluated} boxes"
    return CheckResult("edge", status, summary, seconds, figures, cex, {"undecided": undecided})
