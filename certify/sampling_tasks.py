"""The statistical check's coarse tasks: i.i.d. rejection samples of C, i.i.d. points on dC, and IPOPT starts.

A sample is cut into tasks with fixed quotas (``plan_samples``: the quotas depend on N only);
task t draws with its own generator, ``SeedSequence(seed, spawn_key=(stream, t))``, in batches of
``BATCH`` points, and keeps the first accepted points in draw order up to its quota.  So every
task's samples are i.i.d. from the stated distribution, the tasks are independent of each other,
and the union is N i.i.d. samples, the same N points on any cluster.  Memory is bounded by the
batch: a task holds one batch of points, their condition values (BATCH x vertices), its worst
``keep`` samples and at most 100 violating points, never the N samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from certify.cluster import run_tasks
from certify.evaluator import FastEvaluator
from certify.falsify import distinct, falsify
from certify.results import CheckResult

BATCH = 65_536  # draws per step of a task
TASK_SAMPLES = 250_000  # accepted samples per task (about): 40 tasks for N = 10^7
NLP_TASK_STARTS = 25  # IPOPT starts per task
MAX_BAD = 100  # violating points a task keeps for the re-check
BISECTION_STEPS = 32  # a boundary point is within 2^-32 of the ray's exit distance from a crossing of dC


@dataclass(frozen=True)
class SampleTask:
    """One task of a sample: its quota, draw cap, rejection box, band of h_theta and generator."""

    lo: np.ndarray
    hi: np.ndarray
    quota: int
    max_draws: int
    margin: float
    upper: float  # the band is 0 <= h_theta <= upper (inf: all of C)
    seed: np.random.SeedSequence
    keep: int  # worst samples kept (lowest c): the IPOPT starts are picked from them
    threads: int | None = None  # evaluator threads: 1 on a worker process, the default in-process


def plan_samples(samples: int, task_samples: int = TASK_SAMPLES) -> list[int]:
    """Quotas of the tasks that draw ``samples`` accepted samples: as even as possible, a function of N alone."""
    count = max(1, math.ceil(int(samples) / int(task_samples)))
    base, extra = divmod(int(samples), count)
    return [base + (1 if t < extra else 0) for t in range(count)]


def sample_tasks(samples: int, max_draws: int, common: dict, stream: tuple[int, int],
                 task_samples: int = TASK_SAMPLES) -> list[SampleTask]:
    """The tasks of one sample; ``stream`` is (id, seed), id 0: C, 1: the boundary sample; ``common``: the fields."""
    quotas = plan_samples(samples, task_samples)
    stream_id, seed = stream
    return [SampleTask(quota=q, max_draws=max(1, math.ceil(max_draws * q / samples)),
                       seed=np.random.SeedSequence(int(seed), spawn_key=(stream_id, t)), **common)
            for t, q in enumerate(quotas)]


def _keep_worst(worst_c: np.ndarray, worst_x: np.ndarray, cs: np.ndarray, xs: np.ndarray, keep: int):
    """The ``keep`` lowest finite c so far, with their points (ties in a fixed order)."""
    finite = np.isfinite(cs)
    c = np.concatenate([worst_c, cs[finite]])
    x = np.concatenate([worst_x, xs[finite]])
    if len(c) > keep:
        idx = np.argsort(c, kind="stable")[:keep]
        c, x = c[idx], x[idx]
    return c, x


def _in_band(ev: dict, upper: float) -> np.ndarray:
    """Samples in the band 0 <= h_theta <= upper; a non-finite h_theta not shown outside C by h counts as in it."""
    h_theta = ev["h_theta"]
    unknown = ~np.isfinite(h_theta) & ~ev["outside_h"]
    return ((h_theta >= 0) & (h_theta <= upper)) | unknown


def sample_task(barrier, task: SampleTask) -> dict:
    """Draw until the quota of accepted samples (or the draw cap): counts, worst samples, violating points."""
    system = barrier.system
    rng = np.random.default_rng(task.seed)
    evaluator = FastEvaluator(barrier, threads=task.threads)
    out = {"accepted": 0, "drawn": 0, "in_band_drawn": 0, "violations": 0, "non_finite": 0}
    worst_c, worst_x = np.zeros(0), np.zeros((0, system.n))
    bad: list[np.ndarray] = []
    while out["accepted"] < task.quota and out["drawn"] < task.max_draws:
        pts = system.sample_box(rng, BATCH, task.lo, task.hi)
        out["drawn"] += BATCH
        ev = evaluator.evaluate_on_c(pts, upper=task.upper)
        band = _in_band(ev, task.upper)
        out["in_band_drawn"] += int(band.sum())  # every draw in the band, also past the quota: the acceptance
        idx = np.flatnonzero(band)[: task.quota - out["accepted"]]  # exactly the quota, in draw order
        out["accepted"] += len(idx)
        cs, hs = ev["c"][idx], ev["h_theta"][idx]
        viol = ~(cs >= task.margin)  # NaN counts as a violation
        out["violations"] += int(viol.sum())
        out["non_finite"] += int((~np.isfinite(cs) | ~np.isfinite(hs)).sum())
        worst_c, worst_x = _keep_worst(worst_c, worst_x, cs, pts[idx], task.keep)
        if viol.any() and len(bad) < MAX_BAD:
            bad += list(pts[idx[viol]][: MAX_BAD - len(bad)])
    out.update(worst_c=worst_c, worst_x=worst_x, bad=np.array(bad).reshape(-1, system.n))
    return out


def _h_theta(evaluator: FastEvaluator, x: np.ndarray) -> np.ndarray:
    """h_theta at x, NaN where h < 0 (outside C without the network); no Jacobian, f or g."""
    return evaluator.evaluate_on_c(x, upper=-np.inf)["h_theta"]


def boundary_points(evaluator: FastEvaluator, u: np.ndarray, rng: np.random.Generator, lo, hi) -> np.ndarray:
    """From each u in C, a random ray to the edge of the box [lo, hi], bisected BISECTION_STEPS times onto dC.

    The direction is z / |z| with z ~ N(0, diag(half-widths of the box)^2); the bisection keeps the end
    with h_theta >= 0 (the start u is one), so every point returned is in C and within
    (exit distance) 2^-BISECTION_STEPS of a crossing of dC along its ray.
    """
    d = rng.standard_normal(u.shape) * ((hi - lo) / 2.0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        to_face = np.where(d > 0, (hi - u) / d, np.where(d < 0, (lo - u) / d, np.inf))
    t_in, t_out = np.zeros(len(u)), to_face.min(axis=1)
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (t_in + t_out)
        inside = _h_theta(evaluator, np.clip(u + mid[:, None] * d, lo, hi)) >= 0  # NaN: not shown inside
        t_in, t_out = np.where(inside, mid, t_in), np.where(inside, t_out, mid)
    return np.clip(u + t_in[:, None] * d, lo, hi)


def boundary_task(barrier, task: SampleTask) -> dict:
    """Points on dC (a task): a uniform start in C by rejection, a random ray, bisection; c at each point."""
    system = barrier.system
    rng = np.random.default_rng(task.seed)
    evaluator = FastEvaluator(barrier, threads=task.threads)
    out = {"accepted": 0, "drawn": 0, "in_band_drawn": 0, "violations": 0, "non_finite": 0, "h_theta_max": 0.0}
    worst_c, worst_x = np.zeros(0), np.zeros((0, system.n))
    bad: list[np.ndarray] = []
    while out["accepted"] < task.quota and out["drawn"] < task.max_draws:
        pts = system.sample_box(rng, BATCH, task.lo, task.hi)
        out["drawn"] += BATCH
        h = _h_theta(evaluator, pts)
        out["in_band_drawn"] += int((h >= 0).sum())
        u = pts[np.flatnonzero(h >= 0)[: task.quota - out["accepted"]]]
        if not len(u):
            continue
        x = boundary_points(evaluator, u, rng, task.lo, task.hi)
        ev = evaluator.evaluate(x, keep=("h_theta",))
        cs, hs = ev["c"], ev["h_theta"]
        out["accepted"] += len(x)
        out["h_theta_max"] = max(out["h_theta_max"], float(np.nanmax(hs)))
        viol = ~(cs >= task.margin) | ~np.isfinite(hs)  # NaN counts as a violation
        out["violations"] += int(viol.sum())
        out["non_finite"] += int((~np.isfinite(cs) | ~np.isfinite(hs)).sum())
        worst_c, worst_x = _keep_worst(worst_c, worst_x, cs, x, task.keep)
        if viol.any() and len(bad) < MAX_BAD:
            bad += list(x[viol][: MAX_BAD - len(bad)])
    out.update(worst_c=worst_c, worst_x=worst_x, bad=np.array(bad).reshape(-1, system.n))
    return out


def combine_samples(parts: list[dict], n: int, keep: int) -> dict:
    """The tasks' counts summed, their worst samples merged (in task order), their violating points joined."""
    total: dict = {k: int(sum(p[k] for p in parts)) for k in ("accepted", "drawn", "in_band_drawn", "violations",
                                                              "non_finite")}
    total["h_theta_max"] = max((p.get("h_theta_max", 0.0) for p in parts), default=0.0)
    worst_c = np.concatenate([p["worst_c"] for p in parts]) if parts else np.zeros(0)
    worst_x = np.concatenate([p["worst_x"] for p in parts]) if parts else np.zeros((0, n))
    order = np.argsort(worst_c, kind="stable")[:keep]
    bad = np.concatenate([p["bad"] for p in parts])[:MAX_BAD] if parts else np.zeros((0, n))
    total.update(worst_c=worst_c[order], worst_x=worst_x[order], bad=bad)
    return total


def nlp_task(barrier, item: tuple) -> CheckResult:
    """IPOPT from the given start points (a task): certify.falsify with every start taken from the points."""
    points, margin, seed = item
    return falsify(barrier, margin=margin, starts=len(points), seed_points=points, seed=seed, seed_share=1.0)


def nlp_from_points(barrier, points: np.ndarray, margin: float, seed: int, session, source: str = "statistical-nlp"):
    """IPOPT from every point (tasks of NLP_TASK_STARTS starts): (combined figures, distinct counterexamples)."""
    chunks = [points[s: s + NLP_TASK_STARTS] for s in range(0, len(points), NLP_TASK_STARTS)]
    parts = run_tasks(session, nlp_task, barrier, [(c, float(margin), int(seed) + i) for i, c in enumerate(chunks)])
    statuses: dict[str, int] = {}
    for p in parts:
        for k, v in p.figures.get("return_statuses", {}).items():
            statuses[k] = statuses.get(k, 0) + int(v)
    best = [p.figures["best_t"] for p in parts if p.figures.get("best_t") is not None]
    best_part = min((p for p in parts if p.figures.get("best_t") is not None), key=lambda p: p.figures["best_t"],
                    default=None)
    cex = distinct([ce for p in parts for ce in p.counterexamples], barrier.system.hi - barrier.system.lo)
    for ce in cex:
        ce.source = source
    figures = {
        "starts": int(sum(p.figures.get("starts", 0) for p in parts)),
        "tasks": len(parts),
        "failed_solves": int(sum(p.figures.get("failed_solves", 0) for p in parts)),
        "return_statuses": statuses,
        "best_t": min(best) if best else None,
        "best_x": best_part.figures.get("best_x") if best_part is not None else None,
        "candidates": int(sum(p.figures.get("candidates", 0) for p in parts)),
        "rechecked": len(cex),
        "seconds": float(sum(p.seconds for p in parts)),
    }
    return figures, cex
