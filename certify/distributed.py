"""The sound proof as coarse Dask tasks (fixed subtrees of the branch-and-bound), and the checks of a cluster run.

The proof box is cut into a fixed grid of sub-boxes (``subtree_boxes``: the number depends on
the dimension only, never on the workers), and consecutive sub-boxes are grouped into ``TASK_GROUPS``
tasks.  Each task runs the prover's branch-and-bound (``certify.prove.condition_decider``) from the
first grids of its sub-boxes together, to the end or to its share of the box budget: one batch then
holds the boxes of several sub-boxes, so the fixed cost of a decision (the interval programs' walk,
about 0.1 s per call for a 6-state barrier) is paid once for all of them (measured: 64 tasks of one
sub-box each took 33 s in-process for a 6-state proof that the whole box takes in 9 s).  Boxes are
split by the proof box's scale, as in ``certify.prove``, so a box's fate does not depend on its
group.  The tasks run through ``certify.cluster.run_tasks`` (in-process without a session), and
the verdict and every count are sums over the tasks in task order, so they do not depend on the
number of workers.  The time budget is one deadline for all tasks (``--proof-seconds`` keeps its
meaning of wall time): a task cut short by it leaves undecided boxes, and the verdict is then
inconclusive, never passed; only a proof that hits the time budget can differ between clusters.

``cluster_checks(session, nlp_starts)`` is the ``certify.run.Checks`` of a run on a cluster: the
grid in chunks, the NLP's starts and the proof's subtrees, the statistical check's samples and its
IPOPT starts, all as tasks (the edge proof and the emptiness check stay in-process: they are short).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable

import numpy as np

from certify.cluster import Session, run_tasks
from certify.falsify import start_points
from certify.grid import grid_check
from certify.prove import (
    MAX_PROOF_DIM,
    ProofSettings,
    checked_settings,
    condition_decider,
    proof_box,
    skipped_result,
)
from certify.results import CheckResult
from certify.run import Checks
from certify.sampling_tasks import nlp_from_points
from certify.search import Budget, Region, boxes_volume, branch_and_bound, initial_boxes, stack_boxes
from certify.statistical import StatisticalConfig, statistical_check

TASK_TARGET = 32  # subtrees per proof (about; rounded to a grid)
TASK_GROUPS = 8  # tasks per proof: groups of consecutive subtrees (fixed, so counts never depend on the workers)


def subtree_boxes(lo: np.ndarray, hi: np.ndarray, target: int = TASK_TARGET) -> tuple[np.ndarray, np.ndarray]:
    """A regular grid of about ``target`` sub-boxes covering [lo, hi] (edges exactly lo and hi)."""
    n = lo.size
    per = max(1, int(math.ceil(target ** (1.0 / n))))
    edges = [np.linspace(lo[i], hi[i], per + 1) for i in range(n)]
    for i, e in enumerate(edges):
        e[0], e[-1] = lo[i], hi[i]
    idx = np.stack(np.meshgrid(*[np.arange(per)] * n, indexing="ij"), axis=-1).reshape(-1, n)
    blo = np.stack([edges[i][idx[:, i]] for i in range(n)], axis=1)
    bhi = np.stack([edges[i][idx[:, i] + 1] for i in range(n)], axis=1)
    return blo, bhi


def prove_subtree(barrier, item: dict) -> dict:
    """Branch-and-bound of ``prove`` on a group of sub-boxes of the proof box (a task): counts, undecided boxes,
    violations.

    ``item``: lo, hi ((k, n): the group's sub-boxes), margin, level, settings (ProofSettings: the box budget is this
    task's share) and deadline (time.time() at which the whole proof stops).  The search starts from every
    sub-box's own grid of about 64 boxes, in one queue, and splits by the proof box's scale.  Deterministic for a
    given group and box budget when the deadline is not reached.
    """
    settings: ProofSettings = item["settings"]
    lo, hi = np.atleast_2d(np.asarray(item["lo"], dtype=float)), np.atleast_2d(np.asarray(item["hi"], dtype=float))
    n = barrier.system.n
    seconds = item["deadline"] - time.time()
    if seconds <= 0:  # the proof's time is spent before this subtree started: all of it stays undecided
        return {"boxes_evaluated": 0, "max_depth": 0, "proved_boxes": 0, "outside_boxes": 0,
                "undecided": np.stack([lo, hi], axis=1), "c_lower_bound": None, "counterexamples": [],
                "stopped_by": "time", "seconds": 0.0}
    firsts = [initial_boxes(Region.of(a, b, initial_target=64)) for a, b in zip(lo, hi)]
    start = (np.concatenate([f[0] for f in firsts]), np.concatenate([f[1] for f in firsts]))
    box_lo, box_hi = proof_box(barrier.system)
    decide = condition_decider(barrier, float(item["margin"]), float(item["level"]), settings)
    search = branch_and_bound(decide, Region.of(box_lo, box_hi), Budget(int(settings.max_boxes), float(seconds),
                                                                      int(settings.batch)), boxes=start)
    bounds = np.concatenate(search.bounds) if search.bounds else np.zeros(0)
    return {
        "boxes_evaluated": int(search.evaluated),
        "max_depth": int(search.max_depth),
        "proved_boxes": int(sum(len(p) for p in search.proved)),
        "outside_boxes": int(sum(len(p) for p in search.outside)),
        "undecided": stack_boxes(search.undecided, n),
        "c_lower_bound": float(bounds.min()) if len(bounds) else None,
        "counterexamples": search.counterexamples,
        "stopped_by": search.stopped_by or "done",
        "seconds": search.seconds,
    }


def prove_distributed(barrier, margin: float = 0.0, level: float = 0.0, settings: ProofSettings | None = None,
                      session: Session | None = None, tasks: int = TASK_TARGET, **overrides) -> CheckResult:
    """The proof check of ``certify.prove.prove`` as fixed subtrees (Dask tasks with a session, else in-process).

    ``settings`` (or keyword ``overrides`` of its fields) as for ``prove``: ``max_boxes`` is shared
    evenly among the subtrees, ``max_seconds`` is one deadline for all of them.
    """
    overrides.pop("progress", None)  # the subtrees report no progress
    settings = checked_settings(barrier, settings, overrides, margin, level)
    system = barrier.system
    if system.n > MAX_PROOF_DIM:
        return skipped_result("proof", barrier, "proof")
    lo, hi = proof_box(system)
    blo, bhi = subtree_boxes(lo, hi, tasks)
    groups = [g for g in np.array_split(np.arange(len(blo)), min(TASK_GROUPS, len(blo))) if len(g)]
    share = ProofSettings.with_overrides(settings, {"max_boxes": max(1, -(-int(settings.max_boxes) // len(groups)))})
    start = time.perf_counter()
    deadline = time.time() + float(settings.max_seconds)
    items = [{"lo": blo[g], "hi": bhi[g], "margin": float(margin), "level": float(level), "settings": share,
              "deadline": deadline} for g in groups]
    parts = run_tasks(session, prove_subtree, barrier, items)
    return _combine(parts, system, lo, hi, time.perf_counter() - start, float(margin), len(groups), len(blo))


def _combine(parts: list[dict], system, lo, hi, seconds: float, margin: float, tasks: int, subtrees: int) -> CheckResult:
    """One CheckResult from the subtrees, in task order (so the first counterexample is the same on any cluster)."""
    n = system.n
    undecided = stack_boxes([p["undecided"] for p in parts if len(p["undecided"])], n)
    cex = next((p["counterexamples"] for p in parts if p["counterexamples"]), [])
    lows = [p["c_lower_bound"] for p in parts if p["c_lower_bound"] is not None]
    free = np.ones(n, dtype=bool)
    figures = {
        "margin": margin,
        "tasks": tasks,
        "subtrees": subtrees,
        "boxes_evaluated": sum(p["boxes_evaluated"] for p in parts),
        "proved_boxes": sum(p["proved_boxes"] for p in parts),
        "outside_boxes": sum(p["outside_boxes"] for p in parts),
        "undecided_boxes": int(len(undecided)),
        "undecided_volume": boxes_volume(undecided, free),
        "state_volume": float(np.prod(hi - lo)),
        "max_depth": max(p["max_depth"] for p in parts),
        "c_lower_bound": min(lows) if lows else None,
        "stopped_by_time": sum(p["stopped_by"] == "time" for p in parts),
        "task_seconds": [round(p["seconds"], 3) for p in parts],
    }
    if cex:
        status, summary = "failed", f"counterexample at x = {np.round(cex[0].x, 6).tolist()}: c = {cex[0].c:.3g}"
    elif len(undecided):
        status, summary = "inconclusive", f"{len(undecided)} boxes undecided after {figures['boxes_evaluated']} boxes"
    else:
        status = "passed"
        summary = f"proved on C in {subtrees} subtrees ({tasks} tasks): c >= {figures['c_lower_bound']:.4g}, {figures['boxes_evaluated']} boxes"
    return CheckResult("proof", status, summary, seconds, figures, cex, {"undecided": undecided})


def falsify_distributed(barrier, margin: float = 0.0, starts: int = 100, seed_points=None, seed: int = 0,
                        session: Session | None = None) -> CheckResult:
    """``certify.falsify.falsify`` with its starts cut into tasks: the same start points, each solved on a worker.

    The starts are chosen here exactly as falsify chooses them (half from the seed points, the rest
    random points of C from ``default_rng(seed)``), so every start, and so every solve, is the one
    the in-process check makes.
    """
    t0 = time.perf_counter()
    starts = int(starts)
    if starts < 0:
        raise ValueError("the number of NLP starts must be >= 0")
    if starts == 0:
        return CheckResult("nlp", "skipped", "no NLP starts requested", 0.0, {"starts": 0})
    rng = np.random.default_rng(seed)
    x0s, n_seed = start_points(barrier, starts, seed_points, rng)
    figures, cex = nlp_from_points(barrier, x0s, margin, seed, session, source="nlp")
    figures.update(seeded_starts=int(n_seed), margin=float(margin), seconds_per_start=figures["seconds"] / len(x0s))
    if cex:
        status = "failed"
        summary = (f"{figures['candidates']} of {len(x0s)} starts end below the margin; {len(cex)} distinct re-checked "
                   f"counterexamples, worst c = {cex[0].c:.4g}")
    elif figures["failed_solves"] == len(x0s):
        status, summary = "inconclusive", f"all {len(x0s)} IPOPT solves failed"
    else:
        status = "passed"
        summary = (f"no counterexample from {len(x0s)} starts in {figures['tasks']} tasks ({figures['failed_solves']} "
                   f"failed solves); best t* = {figures['best_t']:.4g}")
    return CheckResult("nlp", status, summary, time.perf_counter() - t0, figures, cex[:100])


def cluster_checks(session: Session | None, nlp_starts: int = 0, boundary: bool = True) -> Checks:
    """The Checks of a run on ``session``'s cluster; ``nlp_starts`` IPOPT starts from the worst statistical samples.

    Without a session the same tasks run in-process (the statistical check's NLP starts included).
    """
    config = StatisticalConfig(nlp_starts=int(nlp_starts), boundary=bool(boundary), session=session)
    statistical: Callable[..., CheckResult] = functools.partial(statistical_check, config=config)
    if session is None:
        return Checks(statistical=statistical)
    return Checks(grid=functools.partial(grid_check, session=session),
                  nlp=functools.partial(falsify_distributed, session=session),
                  prove=functools.partial(prove_distributed, session=session),
                  statistical=statistical)
