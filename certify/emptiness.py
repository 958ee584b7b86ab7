"""Is C empty, or too small to protect anything?  The evidence behind the verdict ``vacuous``.

A claim "for every x in X with h_theta(x) >= 0: c(x) >= m" holds for no state at all when
C = {x in X : h_theta(x) >= 0} is empty, and a CI gate must not pass it.  This check decides,
with evidence a reader can re-run:

* **C is non-empty** only when a concrete point with h_theta >= 0 is found and re-checked with the
  barrier's own float64 evaluation (``barrier.evaluate``, not the grid's fast path or CasADi).
  Candidates: the grid's points of C, the NLP search's end point, the statistical check's samples,
  i.i.d. Monte Carlo points, and, when none of these lies in C, IPOPT maximizing h_theta over X
  from many starts (``maximize_h``).
* **C is empty** when a rigorous interval upper bound of h_theta is below 0 on every box of a
  branch-and-bound cover of X (``prove_empty``: ``certify.interval.barrier_bounds`` with
  ``condition=False``, outward rounding; in any dimension, within the proof's budget).
* **vol(C)** is estimated as a fraction of vol(X): in 2-D and 3-D by the grid's cell count (the
  same area_C the coverage uses), above that by Monte Carlo (i.i.d. uniform points of a box that
  holds C, with a Clopper-Pearson interval at confidence 1 - beta).

A grid count above the Monte Carlo interval (a C that sits on the grid's points) is not believed: the
Monte Carlo estimate is used then.

``--min-volume F`` (a fraction of vol(X), default 0) asks for vol(C) >= F vol(X).  With the default
only non-emptiness is asked for, and it must be *shown*: a C in which no grid point, no sample, no
Monte Carlo point and no IPOPT maximum lies counts as vacuous even when its emptiness is not proved.

Status of the check: ``passed`` (C shown non-empty and, for F > 0, the estimate >= F vol(X)),
``failed`` (C proved empty, or its estimate below F vol(X)), ``inconclusive`` (no point of C found
and emptiness not proved).
"""

from __future__ import annotations

import math
import time
from typing import Callable

import casadi as ca
import numpy as np

from certify.edge import decide_edge
from certify.export import Barrier, barrier_expressions, barrier_parameters, shared_solver
from certify.grid import sampling_box, spread_worst
from certify.interval import has_second_order
from certify.results import CheckResult
from certify.search import Budget, Region, boxes_volume, branch_and_bound, stack_boxes
from pcbf_verify.graph import UnsupportedOperation

DEFAULT_MIN_VOLUME = 0.0
MONTE_CARLO_POINTS = 100_000
RECHECK_LIMIT = 64  # candidates of one source re-checked with barrier.evaluate
MAX_LISTED_WITNESSES = 5

IPOPT_OPTIONS = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "show_eval_warnings": False,  # an overflowing network's NaN evaluations are failed solves, counted, not printed
    "calc_lam_p": False,
    "print_time": False,
    "ipopt.max_iter": 200,
    "ipopt.tol": 1e-10,
    "ipopt.linear_solver": "mumps",
}

_SOLVERS: dict[tuple, "MaximizeSolver"] = {}


def state_volume(barrier: Barrier) -> float:
    """Return vol(X), the product of the state box's widths (periodic states over their period)."""
    system = barrier.system
    return float(np.prod(np.asarray(system.hi, dtype=float) - np.asarray(system.lo, dtype=float)))


def recheck_in_c(barrier: Barrier, points, source: str, limit: int = RECHECK_LIMIT) -> list[dict]:
    """Return the points (at most ``limit``) that barrier.evaluate puts in C: in X, finite, h_theta >= 0; best first."""
    pts = np.asarray(points, dtype=float)
    if pts.size == 0:
        return []
    system = barrier.system
    pts = pts.reshape(-1, system.n)[:limit]
    keep = np.all(np.isfinite(pts), axis=1) & np.all((pts >= system.lo) & (pts <= system.hi), axis=1)
    pts = pts[keep]
    if len(pts) == 0:
        return []
    with np.errstate(all="ignore"):
        h = np.asarray(barrier.evaluate(pts)["h_theta"], dtype=float)
    ok = np.isfinite(h) & (h >= 0)
    order = np.flatnonzero(ok)[np.argsort(-h[ok], kind="stable")]
    return [{"x": pts[i].tolist(), "h_theta": float(h[i]), "source": source} for i in order]


class MaximizeSolver:
    """One IPOPT solver for  max h_theta(x) s.t. x in X  (weights as parameters, built once per structure)."""

    def __init__(self, barrier: Barrier, max_iter: int = 200):
        ex = barrier_expressions(barrier, parametric=True)
        system = barrier.system
        self.n = system.n
        nlp = {"x": ex.x, "p": ex.p, "f": -ex.h_theta}
        options = dict(IPOPT_OPTIONS, **{"ipopt.max_iter": int(max_iter)})
        self.solver = ca.nlpsol("maximize_h", "ipopt", nlp, options)
        self.lbx = np.asarray(system.lo, dtype=float)
        self.ubx = np.asarray(system.hi, dtype=float)

    def solve(self, x0: np.ndarray, p: np.ndarray) -> tuple[bool, str, np.ndarray]:
        """Return the success flag, IPOPT's return status and the final x."""
        try:
            sol = self.solver(x0=x0, p=p, lbx=self.lbx, ubx=self.ubx)
        except RuntimeError as exc:  # an evaluation error (NaN) inside IPOPT: a failed solve, not a crash
            return False, f"error: {str(exc).splitlines()[0][:120]}", np.asarray(x0, dtype=float)
        stats = self.solver.stats()
        return bool(stats.get("success", False)), str(stats.get("return_status", "")), np.asarray(sol["x"]).ravel()


def _solver(barrier: Barrier, max_iter: int) -> MaximizeSolver:
    return shared_solver(_SOLVERS, barrier, max_iter, MaximizeSolver)


def _start_points(barrier: Barrier, rng: np.random.Generator, starts: int, extra=None) -> np.ndarray:
    """Return ``starts`` start points: the highest h_theta among random points of X and of C's box, spread out."""
    system = barrier.system
    lo, hi = sampling_box(barrier)
    pool = [system.sample_box(rng, 10 * starts, lo, hi), system.sample_box(rng, 10 * starts)]
    if extra is not None and np.asarray(extra).size:
        pool.append(np.asarray(extra, dtype=float).reshape(-1, system.n))
    pool_pts = np.vstack(pool)
    with np.errstate(all="ignore"):
        h = np.asarray(barrier.h(pool_pts), dtype=float)
    h = np.where(np.isfinite(h), h, -np.inf)
    return spread_worst(pool_pts, -h, starts, (system.hi - system.lo) / 50.0)


def maximize_h(
    barrier: Barrier,
    starts: int = 20,
    seed: int = 0,
    seed_points: np.ndarray | None = None,
    max_iter: int = 200,
    stop_at_witness: bool = True,
) -> dict:
    """Maximize h_theta over X with IPOPT from many starts; every end point is re-checked with barrier.evaluate.

    Returns the starts run, failed solves, IPOPT's return statuses, the best re-checked h_theta and
    its point, and the witnesses (end points with h_theta >= 0).  ``stop_at_witness`` ends the
    search at the first witness: one point is all non-emptiness needs.
    """
    starts = int(starts)
    result = {"starts": 0, "failed_solves": 0, "return_statuses": {}, "best_h_theta": None, "best_x": None,
              "witnesses": [], "seconds": 0.0}
    if starts <= 0:
        return result
    t0 = time.perf_counter()
    system = barrier.system
    rng = np.random.default_rng(seed)
    x0s = _start_points(barrier, rng, starts, seed_points)
    solver = _solver(barrier, max_iter)
    p = barrier_parameters(barrier)
    best_h, best_x = -math.inf, None
    for x0 in x0s:
        ok, status, x = solver.solve(x0, p)
        result["starts"] += 1
        result["failed_solves"] += int(not ok)
        result["return_statuses"][status] = result["return_statuses"].get(status, 0) + 1
        x = np.clip(np.where(np.isfinite(x), x, x0), system.lo, system.hi)
        with np.errstate(all="ignore"):
            h = float(barrier.evaluate(x[None, :])["h_theta"][0])
        if math.isfinite(h) and h > best_h:
            best_h, best_x = h, x
        if math.isfinite(h) and h >= 0:
            result["witnesses"].append({"x": x.tolist(), "h_theta": h, "source": "ipopt"})
            if stop_at_witness:
                break
    result["best_h_theta"] = best_h if math.isfinite(best_h) else None
    result["best_x"] = best_x.tolist() if best_x is not None else None
    result["seconds"] = time.perf_counter() - t0
    return result


def prove_empty(barrier: Barrier, max_boxes: int = 200_000, max_seconds: float = 30.0, batch: int = 4096) -> dict:
    """Try to prove h_theta < 0 on all of X by interval branch-and-bound (rounding accounted for).

    ``status``: ``empty`` (every box of a cover of X has ub(h_theta) < 0; ``h_theta_upper_bound``
    is the largest of those bounds), ``point_found`` (a box centre with h_theta >= 0, re-checked by
    barrier.evaluate), ``undecided`` (budget spent) or
    ``error`` (an operation the interval code does not bound).
    """
    t0 = time.perf_counter()
    system = barrier.system
    out = {"status": "undecided", "h_theta_upper_bound": None, "boxes_evaluated": 0, "undecided_boxes": 0,
           "undecided_fraction": None, "stopped_by": None, "seconds": 0.0, "witness": None}
    n = system.n
    free = np.ones(n, dtype=bool)
    # About a thousand boxes to start, but never 2^n of them in high dimension: then X itself is the first box.
    target = 1024 if n <= 12 else 1
    try:
        # prove_edge's decision on all of X: ub(h_theta) < 0 decides a box; a centre in C is re-checked in float64.
        decide = decide_edge(barrier, 0.0, has_second_order(barrier))
        region = Region.of(system.lo, system.hi, free, initial_target=target)
        search = branch_and_bound(decide, region, Budget(int(max_boxes), float(max_seconds), int(batch)),
                                  None, "emptiness")
    except (UnsupportedOperation, ValueError, FloatingPointError) as exc:
        out.update(status="error", note=" ".join(str(exc).split())[:300], seconds=time.perf_counter() - t0)
        return out
    undecided = stack_boxes(search.undecided, n)
    bounds = np.concatenate(search.bounds) if search.bounds else np.zeros(0)
    out.update(boxes_evaluated=int(search.evaluated), undecided_boxes=int(len(undecided)),
               undecided_fraction=boxes_volume(undecided, free) / state_volume(barrier),
               stopped_by=search.stopped_by or "done", seconds=time.perf_counter() - t0)
    if search.counterexamples:
        w = search.counterexamples[0]
        out.update(status="point_found", witness={"x": list(map(float, w.x)), "h_theta": float(w.h_theta),
                                                  "source": "interval"})
    elif len(undecided) == 0 and search.evaluated > 0:
        out.update(status="empty", h_theta_upper_bound=float(bounds.max()) if len(bounds) else None)
    return out


def _clopper_pearson(k: int, n: int, beta: float) -> tuple[float, float]:
    """Return the two-sided Clopper-Pearson interval of a binomial proportion at confidence 1 - beta."""
    from scipy.stats import beta as beta_dist

    lower = 0.0 if k == 0 else float(beta_dist.ppf(beta / 2, k, n - k + 1))
    upper = 1.0 if k == n else float(beta_dist.ppf(1 - beta / 2, k + 1, n - k))
    return lower, upper


def monte_carlo_volume(barrier: Barrier, points: int = MONTE_CARLO_POINTS, beta: float = 1e-6, seed: int = 0):
    """Return (estimate, the points drawn, their h_theta): i.i.d. uniform points of a box that holds C.

    vol(C) ~ k/N vol(box) with k of N points in C (barrier.h, float64); the interval is Clopper-Pearson
    at confidence 1 - beta, as a fraction of vol(X).
    """
    system = barrier.system
    lo, hi = sampling_box(barrier)
    rng = np.random.default_rng([int(seed), 0x5EED])
    pts = system.sample_box(rng, int(points), lo, hi)
    with np.errstate(all="ignore"):
        h = np.asarray(barrier.h(pts), dtype=float)
    k = int(np.sum(np.isfinite(h) & (h >= 0)))
    box_fraction = float(np.prod(hi - lo)) / state_volume(barrier)
    p_lo, p_hi = _clopper_pearson(k, len(pts), float(beta))
    estimate = {
        "basis": "monte_carlo",
        "method": f"{len(pts)} i.i.d. uniform points of the box {sampling_box_text(lo, hi)} (which holds C), "
                  "h_theta in float64; Clopper-Pearson interval",
        "points": int(len(pts)),
        "points_in_C": k,
        "fraction": k / len(pts) * box_fraction,
        "volume": k / len(pts) * float(np.prod(hi - lo)),
        "interval": [p_lo * box_fraction, p_hi * box_fraction],
        "confidence": 1.0 - float(beta),
    }
    return estimate, pts, h


def sampling_box_text(lo, hi) -> str:
    return " x ".join(f"[{a:.6g}, {b:.6g}]" for a, b in zip(lo, hi))


def grid_volume(grid: CheckResult | None, x_volume: float) -> dict | None:
    """Return the grid's estimate of vol(C) (cell count), or None when the grid did not run."""
    if grid is None or grid.status in ("error", "skipped"):
        return None
    f = grid.figures
    if f.get("area_C") is None or not f.get("points"):
        return None
    layout = f.get("layout")
    what = (f"cell centres of a {' x '.join(map(str, f['resolution']))} grid" if layout == "grid" and f.get("resolution")
            else f"{f['points']} scrambled Sobol points")
    return {
        "basis": "grid",
        "method": f"{what} over {sampling_box_text(f['box']['lo'], f['box']['hi'])}: points of C times the cell volume",
        "points": int(f["points"]),
        "points_in_C": int(f.get("points_in_C", 0)),
        "fraction": float(f["area_C"]) / x_volume,
        "volume": float(f["area_C"]),
        "interval": None,
        "confidence": None,
    }


def _grid_candidates(grid: CheckResult | None) -> np.ndarray:
    """Points of C the grid found (its spread-out worst points) and, in 2-D, its highest h_theta points."""
    if grid is None:
        return np.zeros((0, 0))
    parts = []
    seeds = grid.artifacts.get("seed_points")
    if seeds is not None and np.asarray(seeds).size:
        parts.append(np.atleast_2d(np.asarray(seeds, dtype=float)))
    h, axes = grid.artifacts.get("h_theta"), grid.artifacts.get("axes")
    if h is not None and axes is not None and len(axes) == 2:
        flat = np.where(np.isfinite(h), h, -np.inf).ravel()
        top = np.argsort(-flat, kind="stable")[:8]
        i, j = np.unravel_index(top, np.shape(h))
        parts.append(np.stack([np.asarray(axes[0])[i], np.asarray(axes[1])[j]], axis=1))
    return np.vstack(parts) if parts else np.zeros((0, 0))


class _Found:
    """The re-checked points of C found so far, by source, and the largest h_theta seen anywhere."""

    def __init__(self):
        self.witnesses: list[dict] = []
        self.sources: dict[str, int] = {}
        self.best = {"h_theta": -math.inf, "x": None, "source": None}

    def consider(self, found: list[dict], source: str) -> None:
        self.sources[source] = self.sources.get(source, 0) + len(found)
        self.witnesses.extend(found)
        for w in found:
            self.see(w["h_theta"], w["x"], w["source"])

    def see(self, h_theta, x, source: str) -> None:
        if h_theta is not None and h_theta > self.best["h_theta"]:
            self.best.update(h_theta=float(h_theta), x=x, source=source)


def _points_of_earlier_checks(barrier: Barrier, by_name: dict, found: _Found) -> None:
    """Re-check what the grid, the NLP and the statistical check already saw in C."""
    found.consider(recheck_in_c(barrier, _grid_candidates(by_name.get("grid")), "grid"), "grid")
    nlp = by_name.get("nlp")
    if nlp is not None and nlp.figures.get("best_x") is not None:
        found.consider(recheck_in_c(barrier, [nlp.figures["best_x"]], "nlp"), "nlp")
    stat = by_name.get("statistical")
    if stat is not None and stat.figures.get("worst_x") is not None:
        found.consider(recheck_in_c(barrier, [stat.figures["worst_x"]], "sampling"), "sampling")


def _monte_carlo_points(barrier: Barrier, points: int, beta: float, seed: int, found: _Found) -> dict:
    """The Monte Carlo volume estimate; its highest points of C are re-checked as witnesses."""
    mc, mc_pts, mc_h = monte_carlo_volume(barrier, points, beta, seed)
    finite = np.isfinite(mc_h)
    if finite.any():
        j = int(np.argmax(np.where(finite, mc_h, -np.inf)))
        found.see(float(mc_h[j]), mc_pts[j].tolist(), "monte_carlo")
    in_c = np.flatnonzero(finite & (mc_h >= 0))
    top = in_c[np.argsort(-mc_h[in_c], kind="stable")[:RECHECK_LIMIT]]
    found.consider(recheck_in_c(barrier, mc_pts[top], "monte_carlo"), "monte_carlo")
    return mc


def _chosen_volume(estimates: list[dict], mc: dict, n: int) -> dict:
    """2-D and 3-D: the grid's cell count (the area the coverage uses), unless it lies above the Monte Carlo interval."""
    chosen = estimates[0] if n <= 3 and estimates[0]["basis"] == "grid" else mc
    if chosen is not mc and chosen["fraction"] > mc["interval"][1]:
        # The grid's count lies above the Monte Carlo interval (confidence 1 - beta): C sits on the grid's points
        # (slivers or dots at the cell centres, say), and the cell count says more than the set holds.
        chosen = dict(mc, grid_disagrees=True)
    return chosen


def _reason(found: _Found, interval: dict | None, chosen: dict, min_volume: float) -> tuple[str, str, bool]:
    """(status, reason, proved_empty) of the emptiness check."""
    nonempty = bool(found.witnesses)
    proved_empty = not nonempty and interval is not None and interval["status"] == "empty"
    if nonempty and chosen["fraction"] >= min_volume:
        return "passed", "nonempty", False
    if nonempty:
        return "failed", "below_min_volume", False
    if proved_empty:
        return "failed", "empty", True
    return "inconclusive", "no_point_found", False


def _summary(reason: str, figures: dict, grid, mc: dict, ipopt, interval) -> str:
    """The check's one line, from its figures."""
    chosen, witnesses, min_volume = figures["volume"], figures["witnesses"], figures["min_volume"]
    frac = chosen["fraction"]
    vol_text = f"vol(C) ~ {chosen['volume']:.4g} ({100 * frac:.4g}% of X, {chosen['basis'].replace('_', ' ')})"
    max_h = figures["max_h_theta_found"]
    max_text = f"max h_theta found {max_h:.4g}" if max_h is not None else "no finite h_theta found"
    if reason == "nonempty":
        w = witnesses[0]
        return (f"C is non-empty: {figures['points_found']} re-checked point(s) with h_theta >= 0 (best h_theta = "
                f"{w['h_theta']:.4g} from {w['source']}); {vol_text}"
                + (f" >= the minimum {100 * min_volume:.4g}% of X" if min_volume > 0 else ""))
    if reason == "below_min_volume":
        return (f"C is non-empty but below --min-volume: {vol_text} < {100 * min_volume:.4g}% of X; "
                f"{figures['points_found']} re-checked point(s) in C")
    if reason == "empty":
        return (f"C is empty: interval bounds give h_theta <= {interval['h_theta_upper_bound']:.4g} < 0 on all of X "
                f"({interval['boxes_evaluated']} boxes, rounding accounted for); {max_text}")
    tried = [f"{grid.figures.get('points', 0)} grid points" if grid is not None else None,
             f"{mc['points']} Monte Carlo points",
             f"{ipopt['starts']} IPOPT maximizations of h_theta ({ipopt['failed_solves']} failed)" if ipopt else None]
    why = {"undecided": f"{interval['undecided_boxes']} boxes undecided ({interval['stopped_by']})" if interval else "",
           "error": "the interval bound could not run"}.get(interval["status"] if interval else "", "not tried")
    return (f"no point of C found ({', '.join(t for t in tried if t)}; {max_text}); emptiness not proved: "
            f"{why}. C is empty or thinner than every check")


def emptiness_check(
    barrier: Barrier,
    checks: list[CheckResult],
    min_volume: float = DEFAULT_MIN_VOLUME,
    starts: int = 20,
    seed: int = 0,
    beta: float = 1e-6,
    max_boxes: int = 200_000,
    max_seconds: float = 30.0,
    monte_carlo_points: int = MONTE_CARLO_POINTS,
    interval_bound: Callable[..., dict] = prove_empty,
) -> CheckResult:
    """Return the check ``emptiness``: is C shown non-empty, proved empty, and is vol(C) >= min_volume vol(X)?

    ``checks`` are the run's earlier checks, whose points of C are re-used as candidates.
    ``min_volume`` is a fraction of vol(X) in [0, 1).  The other parameters are the budgets of its three
    searches (IPOPT ``starts``; the interval bound's ``max_boxes`` and ``max_seconds``; the Monte Carlo
    ``monte_carlo_points`` at confidence 1 - ``beta``), each set from the run's options; ``interval_bound``
    tries to prove h_theta < 0 on X (default ``prove_empty``; tests pass a stand-in).
    """
    t0 = time.perf_counter()
    by_name = {c.name: c for c in checks}
    grid = by_name.get("grid")
    x_volume = state_volume(barrier)
    found = _Found()
    _points_of_earlier_checks(barrier, by_name, found)
    mc = _monte_carlo_points(barrier, monte_carlo_points, beta, seed, found)
    ipopt = None
    if not found.witnesses and int(starts) > 0:
        extra = _grid_candidates(grid)
        ipopt = maximize_h(barrier, starts=int(starts), seed=seed, seed_points=extra if extra.size else None)
        found.consider(ipopt.pop("witnesses"), "ipopt")
        found.see(ipopt["best_h_theta"], ipopt["best_x"], "ipopt")
    interval = None
    if not found.witnesses:
        interval = interval_bound(barrier, max_boxes=max_boxes, max_seconds=max_seconds)
        if interval.get("witness") is not None:
            found.consider(recheck_in_c(barrier, [interval["witness"]["x"]], "interval"), "interval")
    estimates = [e for e in (grid_volume(grid, x_volume), mc) if e is not None]
    chosen = _chosen_volume(estimates, mc, barrier.system.n)
    status, reason, proved_empty = _reason(found, interval, chosen, float(min_volume))
    found.witnesses.sort(key=lambda w: -w["h_theta"])
    best = found.best
    figures = {
        "reason": reason,
        "nonempty": bool(found.witnesses),
        "proved_empty": proved_empty,
        "min_volume": float(min_volume),
        "min_volume_unit": "fraction of vol(X)",
        "state_volume": x_volume,
        "points_found": len(found.witnesses),
        "points_by_source": found.sources,
        "witnesses": found.witnesses[:MAX_LISTED_WITNESSES],
        "max_h_theta_found": best["h_theta"] if math.isfinite(best["h_theta"]) else None,
        "max_h_theta_at": best["x"],
        "max_h_theta_source": best["source"],
        "h_theta_upper_bound": interval["h_theta_upper_bound"] if proved_empty else None,
        "ipopt": ipopt,
        "interval": interval,
        "volume": chosen,
        "volume_estimates": estimates,
    }
    summary = _summary(reason, figures, grid, mc, ipopt, interval)
    return CheckResult("emptiness", status, summary, time.perf_counter() - t0, figures)
