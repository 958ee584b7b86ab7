"""The sound level: interval branch-and-bound proof of the certified claim.

``prove`` shows  c(x) >= m  for every x in X with h_theta(x) >= level;  ``prove_edge``
shows  h_theta < level  on the faces of X along non-periodic coordinates.  Both split
boxes of X and decide them with the rigorous enclosures of ``certify.interval`` and the
linear bounds of ``pcbf_verify.ops.linear`` (each box keeps the best sound bound); box centres are checked on the way, so an invalid
barrier is refuted with a concrete point, re-checked by the barrier's own float64
evaluation (torch / numpy, independent of the interval code).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace

import numpy as np

from certify.interval import barrier_bounds, has_second_order, raw_bounds
from certify.results import CheckResult, Counterexample
from certify.search import Budget, Decision, Region, box_list, boxes_volume, branch_and_bound, stack_boxes
from certify.second_order import available as second_order_available
from certify.second_order import decide_second_order, fourth_available
from pcbf_verify.errors import InputError
from pcbf_verify.graph import UnsupportedOperation

# Sound proofs up to six states: benchmarks/results/prover.md proves a 6-state barrier (h - N^2, 32 x 32 tanh) in
# 84 s and 7 060 boxes with the second-order form on two shared cores.  Above it the statistical level takes over; within it an unfinished proof is inconclusive.
MAX_PROOF_DIM = 6
SPLIT_RULES = ("gap", "widest")


@dataclass(frozen=True)
class ProofSettings:
    """How the proof searches: its budget, its first grid and the bound forms it uses (each with its default).

    ``linear`` adds linear bounds (Barrier.linear_bounds) to the interval forms; ``split`` picks the axis
    ("gap": where the linear bound's sides diverge most, or where the second-order form's Hessians spread
    most on the boxes it leaves; "widest": the widest scaled side); ``second_order``
    adds the quadratic models of ``certify.second_order`` where the barrier has third-order enclosures;
    ``fourth_order`` bounds their Hessians by mean-value forms too (fewer boxes, about 2.5-3 times the time).
    """

    max_boxes: int = 2_000_000
    max_seconds: float = 60.0
    batch: int = 4096
    initial_splits: object = None
    mean_value: bool = True
    linear: bool = True
    split: str = "gap"
    second_order: bool = True
    fourth_order: bool = False

    @classmethod
    def with_overrides(cls, settings: ProofSettings | None, overrides: dict) -> ProofSettings:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise TypeError(f"unknown proof settings: {', '.join(unknown)}")
        return replace(settings or cls(), **overrides)

    def budget(self) -> Budget:
        return Budget(self.max_boxes, self.max_seconds, self.batch)


def check_args(barrier, budget: Budget, **numbers) -> None:
    """Refuse what no proof can run on: a non-barrier, non-finite numbers, a budget that allows nothing."""
    if not hasattr(barrier, "system") or not hasattr(barrier, "evaluate"):
        raise InputError("prove needs a NeuralBarrier or AnalyticBarrier")
    for name, value in numbers.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{name} must be a finite number, got {value!r}")
    budget.validate()


def proof_box(system) -> tuple[np.ndarray, np.ndarray]:
    """The box the proof covers: X, with each periodic axis at least one full turn wide (rounded up).

    The edge rule is skipped along a periodic axis because its two faces are the same angles;
    an X a few ulps narrower than 2 pi there would leave a sliver of angles that no box covers.
    """
    lo, hi = system.lo.copy(), system.hi.copy()
    for i, periodic in enumerate(system.periodic):
        if periodic:
            # float 2 pi is within 1 ulp of the real one, the sum within half an ulp of its result: 4 ulps of each cover it.
            turn = lo[i] + 2 * np.pi
            turn += 4 * np.spacing(abs(turn)) + 4 * np.spacing(2 * np.pi)
            hi[i] = max(hi[i], turn)
    return lo, hi


def _recheck_condition(barrier, points: np.ndarray, margin: float, level: float) -> list[Counterexample]:
    """Return the points that barrier.evaluate (float64, not intervals) confirms as violations."""
    ev = barrier.evaluate(points)
    bad = (ev["h_theta"] >= level) & (ev["c"] < margin)
    order = np.argsort(ev["c"][bad])[:5]
    pts, hs, cs = points[bad][order], ev["h_theta"][bad][order], ev["c"][bad][order]
    return [
        Counterexample(x=list(map(float, p)), h_theta=float(h), c=float(c), source="proof", rechecked=True)
        for p, h, c in zip(pts, hs, cs)
    ]


LINEAR_REACH = 0.5  # linear bounds are tried where the interval bound misses by less than this share of its width


ASPECT = 0.5  # the gap rule only picks sides at least this fraction of the widest (scaled) side


def _gap_axis(band: np.ndarray, rad: np.ndarray, free_scale: np.ndarray) -> np.ndarray:
    """The axis along which the two sides of the best bound's lines diverge most, |band_i| rad_i.

    Only sides at least ASPECT of the widest scaled side compete, so boxes never grow thin
    along one axis while the bound's slack comes from the others (-1: no usable score).
    """
    rel = rad / free_scale
    wide = rel >= ASPECT * np.max(rel, axis=1, keepdims=True)
    score = np.where(wide, np.abs(band) * rad, -1.0)
    axis = np.argmax(score, axis=1)
    return np.where(np.isfinite(score).all(axis=1) & (score.max(axis=1) > 0), axis, -1)


def decide_condition(barrier, margin: float, level: float, mean_value: bool, linear: bool = True,
                      split: str = "gap", free_scale: np.ndarray | None = None, second_order: bool = False,
                      fourth_order: bool = False):
    """Return the decision function of ``prove``: outside C, proved, or a counterexample.

    Passes, each on the boxes the previous one left: the natural form of h_theta alone (far
    outside C); the natural form of c; the mean-value interval form with its Lagrangian bound
    on {h_theta >= level}; linear bounds (``Barrier.linear_bounds``) with theirs.  Every bound
    is sound, so each box keeps the best of them; the linear bounds also choose the split axis.
    """

    def ok(lower: np.ndarray) -> np.ndarray:
        return lower > margin if margin == 0 else lower >= margin

    def decide(lo: np.ndarray, hi: np.ndarray) -> Decision:
        K = len(lo)
        outside = raw_bounds(barrier, lo, hi, order=0)["h_theta"].hi < level
        lower = np.full(K, -np.inf)
        proved = np.zeros(K, dtype=bool)
        axis = np.full(K, -1)
        rest = np.flatnonzero(~outside)
        if len(rest):
            nat = raw_bounds(barrier, lo[rest], hi[rest], order=1)
            outside[rest] = nat["h_theta"].hi < level
            lower[rest] = np.max(nat["c_v"].lo, axis=1)
            proved[rest] = ~outside[rest] & ok(lower[rest])
        rest = np.flatnonzero(~(outside | proved))
        cex: list[Counterexample] = []
        if len(rest):
            bb = barrier_bounds(barrier, lo[rest], hi[rest], mean_value=mean_value, level=level)
            out2 = bb.h_theta.hi < level
            # c_lower_in_set bounds c only where h_theta >= level, which is all the claim needs.
            low2 = np.maximum(bb.c_lower_in_set, lower[rest])
            pr2 = ~out2 & ok(low2)
            outside[rest[out2]] = True
            proved[rest[pr2]] = True
            lower[rest] = low2
            # A centre whose enclosures say h_theta >= level and c < margin is a violation.
            undecided = ~(out2 | pr2)
            suspect = undecided & (bb.mid_h_theta.lo >= level) & (np.max(bb.mid_c_v.hi, axis=1) < margin)
            if suspect.any():
                cex = _recheck_condition(barrier, bb.mid[suspect], margin, level)
            # Linear bounds only where they may decide the box: within LINEAR_REACH of the interval width.
            c_width = np.max(bb.c_v.hi - bb.c_v.lo, axis=1)
            h_width = bb.h_theta.hi - bb.h_theta.lo
            near = (margin - low2 <= LINEAR_REACH * c_width) | (bb.h_theta.hi - level <= LINEAR_REACH * h_width)
            rest = rest[undecided & (near | (LINEAR_REACH >= 1.0))]
        # Linear bounds last (they cost the most per box), on what the interval forms left.
        lin = barrier.linear_bounds(lo[rest], hi[rest]) if (linear and len(rest) and not cex) else None
        if lin is not None:
            in_set, band = lin.c_lower_in_set(level)
            outside[rest] = lin.h_theta.hi < level
            lower[rest] = np.maximum(lower[rest], np.maximum(in_set, np.max(lin.c_v.lo, axis=1)))
            proved[rest] = ~outside[rest] & ok(lower[rest])
            if split == "gap":
                axis[rest] = _gap_axis(band, lin.rad, free_scale)
        rest = np.flatnonzero(~(outside | proved))
        children = None
        if second_order and len(rest) and not cex:
            # The quadratic models last, on every box the other forms left (they cost the most per box).
            pr3, out3, low3, axis3, kids = decide_second_order(barrier, lo[rest], hi[rest], margin, level, fourth_order)
            outside[rest[out3]] = True
            proved[rest[pr3]] = True
            lower[rest[pr3]] = np.maximum(lower[rest[pr3]], low3[pr3])
            if split == "gap":
                axis[rest] = np.where(axis3 >= 0, axis3, axis[rest])
                children = replace(kids, index=rest[kids.index])
        bound = np.where(proved, lower, np.nan)
        return Decision(proved=proved, outside=outside, bound=bound, counterexamples=cex,
                         split=axis if split == "gap" else None, children=children)

    return decide


def condition_decider(barrier, margin: float, level: float, settings: ProofSettings):
    """``decide_condition`` with the forms ``settings`` asks for and the barrier has (prove and its Dask subtrees)."""
    lo, hi = proof_box(barrier.system)
    mean_value = settings.mean_value and has_second_order(barrier)
    second = settings.second_order and mean_value and second_order_available(barrier)
    return decide_condition(barrier, margin, level, mean_value, settings.linear, settings.split, hi - lo, second,
                            settings.fourth_order)


def skipped_result(name: str, barrier, what: str) -> CheckResult:
    n = barrier.system.n
    return CheckResult(
        name=name,
        status="skipped",
        summary=f"{what} skipped: the state has {n} dimensions; interval branch-and-bound is run up to "
        f"{MAX_PROOF_DIM} (the statistical level takes over)",
        seconds=0.0,
        figures={"dimension": n, "max_dimension": MAX_PROOF_DIM},
    )


def error_result(name: str, exc: Exception, seconds: float) -> CheckResult:
    return CheckResult(
        name=name, status="error", summary=f"{name} could not run: {' '.join(str(exc).split())[:300]}", seconds=seconds
    )


def checked_settings(barrier, settings, overrides: dict, margin: float, level: float) -> ProofSettings:
    """``settings`` with the keyword ``overrides`` applied, checked with the arguments (InputError otherwise)."""
    settings = ProofSettings.with_overrides(settings, overrides)
    check_args(barrier, settings.budget(), margin=margin, level=level)
    if settings.split not in SPLIT_RULES:
        raise InputError(f"split must be one of {SPLIT_RULES}, got {settings.split!r}")
    return settings


def prove(
    barrier,
    margin: float = 0.0,
    level: float = 0.0,
    settings: ProofSettings | None = None,
    progress: Callable[[float, str], None] | None = None,
    **overrides,
) -> CheckResult:
    """Return the proof check: c(x) >= margin for all x in X with h_theta(x) >= level, by interval B&B.

    passed: every box of X is outside {h_theta >= level} or has lb(c) >= margin (> when
    margin is 0); failed: a box centre violates the condition, re-checked in float64;
    inconclusive: boxes left undecided at the budget (never passed); skipped above MAX_PROOF_DIM dimensions.
    ``settings`` (or keyword ``overrides`` of its fields, e.g. ``max_seconds=30``) sets the search.
    """
    settings = checked_settings(barrier, settings, overrides, margin, level)
    system = barrier.system
    if system.n > MAX_PROOF_DIM:
        return skipped_result("proof", barrier, "proof")
    lo, hi = proof_box(system)
    region = Region.of(lo, hi, initial_splits=settings.initial_splits)
    mean_value = settings.mean_value and has_second_order(barrier)
    try:
        decide = condition_decider(barrier, float(margin), float(level), settings)
        search = branch_and_bound(decide, region, settings.budget(), progress, "proof")
    except UnsupportedOperation as exc:
        return error_result("proof", exc, 0.0)
    figures, artifacts = _proof_figures(barrier, search, region, float(margin), float(level))
    figures.update(mean_value_form=bool(mean_value), split_rule=settings.split,
                   linear_bounds=bool(settings.linear and barrier.linear_bounds(lo[None], lo[None]) is not None),
                   second_order_form=bool(settings.second_order and mean_value and second_order_available(barrier)),
                   hessian_mean_value=bool(settings.second_order and settings.fourth_order and mean_value
                                           and second_order_available(barrier) and fourth_available(barrier)))
    return CheckResult(
        name="proof",
        status=_status(search, figures),
        summary=_summary(search, figures, _tight_range(barrier, artifacts["undecided"], figures)),
        seconds=search.seconds,
        figures=figures,
        counterexamples=search.counterexamples,
        artifacts=artifacts,
    )


def _proof_figures(barrier, search, region: Region, margin: float, level: float) -> tuple[dict, dict]:
    """The proof's figures for the certificate, and its boxes (proved, outside, undecided) for the figures."""
    n, free = barrier.system.n, region.free
    proved, outside, undecided = (stack_boxes(search.proved, n), stack_boxes(search.outside, n),
                                  stack_boxes(search.undecided, n))
    bounds = np.concatenate(search.bounds) if search.bounds else np.zeros(0)
    figures = {
        "margin": margin,
        "level": level,
        "boxes_evaluated": int(search.evaluated),
        "proved_boxes": int(len(proved)),
        "outside_boxes": int(len(outside)),
        "undecided_boxes": int(len(undecided)),
        "proved_volume": boxes_volume(proved, free),
        "outside_volume": boxes_volume(outside, free),
        "undecided_volume": boxes_volume(undecided, free),
        "state_volume": float(np.prod(region.hi - region.lo)),
        "max_depth": int(search.max_depth),
        "c_lower_bound": float(bounds.min()) if len(bounds) else None,
        "boxes_per_second": float(search.evaluated / search.seconds) if search.seconds > 0 else None,
        "stopped_by": search.stopped_by or "done",
        "undecided": box_list(undecided),
    }
    return figures, {"proved": proved, "outside": outside, "undecided": undecided}


def _status(search, figures: dict) -> str:
    if search.counterexamples:
        return "failed"
    return "inconclusive" if figures["undecided_boxes"] else "passed"


TIGHT_CENTRES = 200  # undecided boxes whose centres the summary of a finished, inconclusive proof evaluates


def _tight_range(barrier, undecided: np.ndarray, figures: dict) -> tuple[float, float] | None:
    """The range of c at the centres of the undecided boxes of a proof that ran to its end (``stopped_by`` done).

    Such a proof left only boxes too thin to split further (``certify.search.MIN_REL_WIDTH``): the condition is
    tight there, c equal to the margin within rounding, which no enclosure can show to hold.  None otherwise.
    """
    if figures["stopped_by"] != "done" or not len(undecided):
        return None
    centres = 0.5 * (undecided[:TIGHT_CENTRES, 0] + undecided[:TIGHT_CENTRES, 1])
    c = barrier.evaluate(centres)["c"]
    return (float(np.min(c)), float(np.max(c))) if np.all(np.isfinite(c)) else None


def _summary(search, figures: dict, tight: tuple[float, float] | None = None) -> str:
    margin, level = figures["margin"], figures["level"]
    if search.counterexamples:
        cx = search.counterexamples[0]
        return f"counterexample at x = {np.round(cx.x, 6).tolist()}: h_theta = {cx.h_theta:.3g}, c = {cx.c:.3g} < {margin:g}"
    if figures["undecided_boxes"]:
        share = 100 * figures["undecided_volume"] / figures["state_volume"]
        text = (f"{figures['undecided_boxes']} boxes undecided ({share:.3g}% of X) "
                f"after {search.evaluated} boxes ({figures['stopped_by']})")
        if tight is not None:
            needs = "c > 0 (strictly, at margin 0)" if margin == 0 else f"c >= {margin:g}"
            text += (f"; each is too thin to split further, and c at their centres is {tight[0]:.3g} to "
                     f"{tight[1]:.3g}: the condition is tight there, where the claim needs {needs}, which no "
                     "interval bound can show")
        return text
    lb = figures["c_lower_bound"]
    lb_text = f"c >= {lb:.4g}" if lb is not None else "C is empty"
    where = f"on {{h_theta >= {level:g}}}" if level else "on C"
    return f"proved {where}: {lb_text} (margin {margin:g}), {search.evaluated} boxes, rounding accounted"
