"""The dense-grid check: c(x) on a fine grid of C (2-D/3-D) or on Sobol points, with the re-check.

The evaluation itself is ``certify.evaluator.FastEvaluator`` (matrix-form network, compacted
chunks).  The points are cut into fixed chunks (``GRID_TASK_POINTS``, a multiple of the
evaluator's chunk so every point is computed bitwise as in one piece); with a cluster session
(certify/cluster.py) each chunk is one Dask task, and the figures do not depend on the workers.
Every violating point the grid reports is re-checked with the barrier's own (torch) evaluation
before it counts.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.stats import qmc

from certify.cluster import Session, run_tasks
from certify.evaluator import EVALUATOR_CHUNK, FastEvaluator
from certify.results import CheckResult, Counterexample
from pcbf_verify.barrier import Barrier

__all__ = ["FastEvaluator", "grid_check", "recheck", "sampling_box", "spread_worst"]

GRID_TASK_POINTS = 16 * EVALUATOR_CHUNK  # points per grid task: a multiple of the evaluator's chunk
SEEDS_OUT = 50  # the worst points of C handed to IPOPT as starts


def recheck(barrier: Barrier, points: np.ndarray, margin: float, source: str) -> list[Counterexample]:
    """Counterexamples among points that the barrier's own evaluation confirms: x in X, h_theta >= 0, c < margin."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    if points.size == 0:
        return []
    system = barrier.system
    inside = np.all((points >= system.lo) & (points <= system.hi), axis=1) & np.all(np.isfinite(points), axis=1)
    points = points[inside]
    if len(points) == 0:
        return []
    ev = barrier.evaluate(points)
    ok = (ev["h_theta"] >= 0) & (ev["c"] < margin)
    return [
        Counterexample(x=points[i].tolist(), h_theta=float(ev["h_theta"][i]), c=float(ev["c"][i]), source=source, rechecked=True)
        for i in np.flatnonzero(ok)
    ]


def spread_worst(points: np.ndarray, values: np.ndarray, count: int, min_dist: np.ndarray) -> np.ndarray:
    """Up to ``count`` points of lowest value, greedily kept apart by ``min_dist`` (per coordinate, box distance)."""
    if len(points) == 0 or count <= 0:
        return np.zeros((0, points.shape[1] if points.ndim == 2 else 0))
    keep = max(50 * count, 1000)
    if len(values) > keep:
        # Only the lowest `keep` values are ever looked at: partition first, sort only those.
        part = np.argpartition(values, keep - 1)[:keep]
        order = part[np.argsort(values[part], kind="stable")]
    else:
        order = np.argsort(values, kind="stable")
    cand = points[order]
    # Greedy in value order: take the best candidate not yet blocked, then block every candidate
    # within min_dist of it in all coordinates.  One vector operation per chosen point.
    blocked = np.zeros(len(cand), dtype=bool)
    chosen: list[int] = []
    i = 0
    while len(chosen) < count:
        free = np.flatnonzero(~blocked[i:])
        if len(free) == 0:
            break
        i += int(free[0])
        chosen.append(i)
        blocked |= np.all(np.abs(cand - cand[i]) <= min_dist, axis=1)
    return cand[chosen]


def sampling_box(barrier: Barrier) -> tuple[np.ndarray, np.ndarray]:
    """A box that holds all of C: S's box (clipped to X) when h_theta <= h, else all of X."""
    system = barrier.system
    if not barrier.below_h:
        # An h_theta that is not below h may reach outside S, so only X bounds its set.
        return system.lo, system.hi
    lo, hi = system.safe_set_bounds()
    lo, hi = np.maximum(lo, system.lo), np.minimum(hi, system.hi)
    if np.any(lo >= hi):
        return system.lo, system.hi
    return lo, hi


@dataclass(frozen=True)
class GridLayout:
    """The grid check's points, rebuilt from a few numbers anywhere: cell centres of a 2-D/3-D grid, or Sobol points.

    ``points(start, stop)`` gives rows start..stop of the full point array, bitwise the same on
    any worker (the grid by its row-major index, the scrambled Sobol sequence by fast-forward).
    """

    lo: np.ndarray
    hi: np.ndarray
    per_axis: tuple[int, ...] | None  # None: Sobol points
    count: int
    seed: int

    @property
    def axes(self) -> list[np.ndarray] | None:
        if self.per_axis is None:
            return None
        return [self.lo[i] + (np.arange(k) + 0.5) * (self.hi[i] - self.lo[i]) / k for i, k in enumerate(self.per_axis)]

    @property
    def cell(self) -> float:
        if self.per_axis is None:
            return float(np.prod(self.hi - self.lo)) / self.count
        return float(np.prod((self.hi - self.lo) / np.array(self.per_axis)))

    def points(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        stop = self.count if stop is None else min(int(stop), self.count)
        if self.per_axis is not None:
            axes = self.axes
            index = np.unravel_index(np.arange(start, stop), self.per_axis)  # the row-major order of meshgrid "ij"
            return np.stack([axes[i][index[i]] for i in range(len(axes))], axis=1)
        sampler = qmc.Sobol(self.lo.size, scramble=True, seed=self.seed)
        if start:
            sampler.fast_forward(int(start))
        with warnings.catch_warnings():
            # Rows start..stop of the first 2^m points: the balance scipy warns about is that of the whole sequence.
            warnings.filterwarnings("ignore", message="The balance properties of Sobol", category=UserWarning)
            return qmc.scale(sampler.random(stop - start), self.lo, self.hi)


def grid_layout(barrier: Barrier, resolution: int, max_points: int, seed: int) -> GridLayout:
    """The points to evaluate: a 2-D/3-D grid of cell centres or (higher dimension) scrambled Sobol points."""
    system = barrier.system
    n = system.n
    if n == 2:
        lo, hi = system.lo, system.hi
        per_axis: tuple[int, ...] | None = (int(resolution),) * 2
    else:
        lo, hi = sampling_box(barrier)
        per_axis = (max(2, int(np.floor(max_points ** (1.0 / 3.0) + 1e-9))),) * 3 if n == 3 else None
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    count = int(np.prod(per_axis)) if per_axis is not None else int(max_points)
    return GridLayout(lo, hi, per_axis, count, int(seed))


def _grid_task(barrier: Barrier, item: tuple) -> dict:
    """One grid chunk (a task): h, h_theta, c, outside_h and the work counts at rows start..stop of the layout."""
    layout, start, stop, threads = item
    return FastEvaluator(barrier, threads=threads).evaluate_on_c(layout.points(start, stop))


def evaluate_layout(barrier: Barrier, layout: GridLayout, session: Session | None = None) -> tuple[np.ndarray, dict]:
    """All points of the layout and evaluate_on_c at them, as fixed chunks (tasks on the session's cluster).

    The chunks are a multiple of the evaluator's own chunk, so every point is computed by the
    same matrix products as in one piece: the values are bitwise those of the in-process run.
    """
    points = layout.points()
    if session is None:
        return points, FastEvaluator(barrier).evaluate_on_c(points)
    items = [(layout, s, min(s + GRID_TASK_POINTS, layout.count), 1) for s in range(0, layout.count, GRID_TASK_POINTS)]
    parts = run_tasks(session, _grid_task, barrier, items)
    ev: dict = {k: np.concatenate([p[k] for p in parts]) for k in ("h", "h_theta", "c", "outside_h")}
    ev.update({k: int(sum(p[k] for p in parts)) for k in ("network", "condition")})
    return points, ev


def _coverage_figures(indicator, points: np.ndarray, in_c: np.ndarray, cell: float, kernel_area) -> dict:
    """Coverage vol(C ∩ K)/vol(K) and leak vol(C \\ K) on the grid, K given by its indicator."""
    kernel = np.asarray(indicator(points), dtype=bool).reshape(-1)
    k_count = int(kernel.sum())
    return {
        "kernel_area_grid": k_count * cell,
        "kernel_area": float(kernel_area) if kernel_area is not None else k_count * cell,
        "coverage": (int((in_c & kernel).sum()) / k_count) if k_count else None,
        "leak": int((in_c & ~kernel).sum()) * cell,
    }


def _violation_clusters(violating: np.ndarray, axes, points: np.ndarray, c: np.ndarray, cell: float) -> list[dict]:
    """Connected clusters of violating grid points (8- or 26-connected), worst first, each with its worst point."""
    shape = tuple(len(a) for a in axes)
    labels, count = ndimage.label(violating.reshape(shape), structure=np.ones((3,) * len(shape)))
    flat = labels.ravel()
    idx = np.flatnonzero(flat)
    lab = flat[idx]
    cv = np.where(np.isfinite(c[idx]), c[idx], -np.inf)
    clusters = []
    for k in range(1, count + 1):
        members = idx[lab == k]
        worst = members[np.argmin(cv[lab == k])]
        pts = points[members]
        clusters.append({"size": int(len(members)), "volume": len(members) * cell, "worst_x": points[worst].tolist(),
                         "worst_c": float(c[worst]), "bbox_lo": pts.min(axis=0).tolist(),
                         "bbox_hi": pts.max(axis=0).tolist()})
    clusters.sort(key=lambda d: d["worst_c"] if np.isfinite(d["worst_c"]) else -np.inf)
    return clusters


def _grid_status(counterexamples: list, figures: dict, clusters: int | None) -> tuple[str, str]:
    """The grid check's status and one-line summary from what it found."""
    n_viol, n_in_c, margin = figures["violations"], figures["points_in_C"], figures["margin"]
    if counterexamples:
        where = f" ({clusters} clusters)" if clusters is not None else ""
        worst = min(ce.c for ce in counterexamples)
        return "failed", f"{n_viol} of {n_in_c} points of C violate c >= {margin:g}{where}; worst re-checked c = {worst:.4g}"
    if n_viol:
        return "inconclusive", f"{n_viol} grid points flagged but none confirmed by the re-check"
    if n_in_c == 0:
        return "inconclusive", "no grid point lies in C (h_theta >= 0): the set is empty or thinner than the grid"
    return "passed", f"no violation on {figures['points']} points ({n_in_c} in C); min c = {figures['min_margin']:.4g}"


def _classify(ev: dict, margin: float) -> dict[str, np.ndarray]:
    """Masks over the points: in C, violating (non-finite values that may lie in C count), and suspicious."""
    h_theta, c = ev["h_theta"], ev["c"]
    finite = np.isfinite(h_theta) & np.isfinite(c)
    in_c = (h_theta >= 0) & finite
    # Outside C for sure: h < 0 (h_theta not computed there) or a finite h_theta < 0 (c not needed).
    outside = ev["outside_h"] | (np.isfinite(h_theta) & (h_theta < 0))
    # A non-finite value at a point that may lie in C is treated as a violation: nothing is shown there.
    suspicious = ~finite & ~outside
    return {"in_c": in_c, "violating": (in_c & (c < margin)) | suspicious, "suspicious": suspicious}


def _point_figures(ev: dict, masks: dict, layout: GridLayout, margin: float) -> dict:
    """The grid check's figures that come from the evaluation alone."""
    in_c, c, cell = masks["in_c"], ev["c"], layout.cell
    n_in_c, n_viol = int(in_c.sum()), int(masks["violating"].sum())
    return {
        "points": int(layout.count),
        "layout": "grid" if layout.per_axis is not None else "sobol",
        "resolution": list(layout.per_axis) if layout.per_axis is not None else None,
        "box": {"lo": layout.lo.tolist(), "hi": layout.hi.tolist()},
        "margin": float(margin),
        "points_in_C": n_in_c,
        "min_margin": float(c[in_c].min()) if n_in_c else None,
        "violations": n_viol,
        "violation_fraction": (n_viol / n_in_c) if n_in_c else 0.0,
        "non_finite": int(masks["suspicious"].sum()),
        "area_C": n_in_c * cell,
        "area_h": int((ev["h"] >= 0).sum()) * cell,
        "cell_volume": cell,
        # How much work each point needed: the network only where h >= 0, the Jacobian, f and g only where h_theta >= 0.
        "evaluations": {"outside_by_h": int(ev["outside_h"].sum()), "network": ev["network"], "condition": ev["condition"]},
    }


def _recheck_violations(barrier: Barrier, points: np.ndarray, c: np.ndarray, violating: np.ndarray,
                        clusters: list[dict], margin: float) -> list[Counterexample]:
    """Re-check the worst point of every cluster and the 20 worst violating points overall."""
    viol_idx = np.flatnonzero(violating)
    check = [np.array(cl["worst_x"]) for cl in clusters[:200]]
    if len(viol_idx):
        order = viol_idx[np.argsort(np.where(np.isfinite(c[viol_idx]), c[viol_idx], -np.inf))[:20]]
        check += list(points[order])
    return recheck(barrier, np.array(check), margin, "grid") if check else []


def grid_check(
    barrier: Barrier,
    margin: float = 0.0,
    resolution: int = 1000,
    max_points: int = 1_000_000,
    seed: int = 0,
    kernel=None,
    kernel_area: float | None = None,
    session: Session | None = None,
) -> CheckResult:
    """Dense evaluation of c on C: min margin, violating points and clusters, worst points, area and kernel coverage.

    ``kernel`` is the viability kernel K for coverage and leak: None for the system's own closed
    form (``system.kernel``, with ``system.kernel_area``), False for none, or an indicator, points
    (N, n) -> bool (N,), e.g. an HJ ground truth's ``contains`` (pcbf_verify.groundtruth.kernel_choice);
    ``kernel_area`` is its exact volume where known, else the grid counts it.  ``session``
    (certify/cluster.py) runs the chunks as Dask tasks; the figures are the same without it.
    Eight parameters, one above the rule: the first seven are the call of certify.run and of
    ``KernelChoice.grid_arguments`` that other modules make, and the session is what distribution adds.
    """
    t0 = time.perf_counter()
    system = barrier.system
    if int(resolution) < 2 or int(max_points) < 1:
        raise ValueError("grid resolution must be >= 2 and max_points >= 1")
    layout = grid_layout(barrier, int(resolution), int(max_points), seed)
    points, ev = evaluate_layout(barrier, layout, session)
    masks = _classify(ev, margin)
    in_c, violating, c, cell, axes = masks["in_c"], masks["violating"], ev["c"], layout.cell, layout.axes
    figures = _point_figures(ev, masks, layout, margin)
    figures["area_S"] = int(system.in_true_safe_set(points).sum()) * cell
    if kernel is None:
        kernel, kernel_area = system.kernel, system.kernel_area
    indicator = kernel if callable(kernel) else None
    if indicator is not None:
        figures.update(_coverage_figures(indicator, points, in_c, cell, kernel_area))
    clusters = _violation_clusters(violating, axes, points, c, cell) if axes is not None and figures["violations"] else []
    figures["clusters_total"] = len(clusters)
    figures["clusters"] = clusters[:50]
    # Seeds for IPOPT: the lowest c in C, spread out so the starts do not all land in one valley.
    cand = np.flatnonzero(in_c)
    worst_pts = spread_worst(points[cand], c[cand], SEEDS_OUT, (layout.hi - layout.lo) / 50.0)
    figures["worst_points"] = [{"x": p.tolist()} for p in worst_pts[:10]]
    counterexamples = _recheck_violations(barrier, points, c, violating, clusters, margin)
    figures["rechecked"] = len(counterexamples)
    status, summary = _grid_status(counterexamples, figures, len(clusters) if axes is not None else None)
    artifacts: dict = {"seed_points": worst_pts, "kernel_indicator": indicator}
    if axes is not None and len(axes) == 2:
        shape = (len(axes[0]), len(axes[1]))
        artifacts.update({"indexing": "ij", "axes": axes, "h_theta": ev["h_theta"].reshape(shape), "c": c.reshape(shape),
                          "h": ev["h"].reshape(shape)})
    return CheckResult("grid", status, summary, time.perf_counter() - t0, figures, counterexamples, artifacts)
