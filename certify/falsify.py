"""Falsification with IPOPT: the most violating point of C, from many starts.

Epigraph form, with the network weights as NLP parameters so the solver is
built once per (system, architecture) and re-solved for new weights:

    min_{x, t} t   s.t.   c_v(x) <= t  for every vertex v,   h_theta(x) >= 0,   x in X.

A start that ends with t* < margin is only a candidate: it becomes a
counterexample when the barrier's own float64 evaluation confirms h_theta >= 0
and c < margin at the (clipped) point.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from certify.export import Barrier, barrier_expressions, barrier_parameters, shared_solver
from certify.grid import FastEvaluator, recheck, sampling_box
from certify.results import CheckResult
from pcbf_verify.sampling import rejection_sample

IPOPT_OPTIONS = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "ipopt.max_iter": 200,
    "ipopt.tol": 1e-8,
    "ipopt.linear_solver": "mumps",
    # A network that overflows makes IPOPT meet NaN/inf; the solve then fails and is counted as failed,
    # so CasADi's own warnings about it (printed to stderr, even under --quiet) say nothing more.
    "show_eval_warnings": False,
    "calc_lam_p": False,  # the multipliers of the weights are never used (and warn when they are NaN)
}

_SOLVERS: dict[tuple, "FalsifySolver"] = {}


class FalsifySolver:
    """One IPOPT solver for a barrier structure; ``solve`` takes a start point and the weights."""

    def __init__(self, barrier: Barrier, max_iter: int = 200):
        ex = barrier_expressions(barrier, parametric=True)
        system = barrier.system
        self.n = system.n
        self.k = ex.c_v.numel()
        t = ca.SX.sym("t")
        w = ca.vertcat(ex.x, t)
        g = ca.vertcat(ex.c_v - t, ex.h_theta)
        nlp = {"x": w, "p": ex.p, "f": t, "g": g}
        options = dict(IPOPT_OPTIONS, **{"ipopt.max_iter": int(max_iter)})
        self.solver = ca.nlpsol("falsify", "ipopt", nlp, options)
        self.lbx = np.concatenate([system.lo, [-np.inf]])
        self.ubx = np.concatenate([system.hi, [np.inf]])
        self.lbg = np.concatenate([np.full(self.k, -np.inf), [0.0]])
        self.ubg = np.concatenate([np.zeros(self.k), [np.inf]])

    def solve(self, x0: np.ndarray, t0: float, p: np.ndarray) -> tuple[bool, str, np.ndarray, float]:
        """Success flag, IPOPT return status, the final x and t."""
        try:
            sol = self.solver(x0=np.concatenate([x0, [t0]]), p=p, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        except RuntimeError as exc:  # an evaluation error (NaN) inside IPOPT; counted as a failed solve
            return False, f"error: {str(exc).splitlines()[0][:120]}", np.asarray(x0, dtype=float), float("nan")
        stats = self.solver.stats()
        w = np.asarray(sol["x"]).ravel()
        return bool(stats.get("success", False)), str(stats.get("return_status", "")), w[: self.n], float(w[self.n])


def get_solver(barrier: Barrier, max_iter: int = 200) -> FalsifySolver:
    """The cached solver for the barrier's structure and iteration cap (built on first use)."""
    return shared_solver(_SOLVERS, barrier, max_iter, FalsifySolver)


def sample_c(barrier: Barrier, rng: np.random.Generator, count: int, max_draws: int = 400_000) -> np.ndarray:
    """Up to ``count`` uniform points of C by rejection from a box that holds C."""
    lo, hi = sampling_box(barrier)
    evaluator = FastEvaluator(barrier)
    points, _ = rejection_sample(lambda x: evaluator.evaluate(x, keep=("h_theta",))["h_theta"] >= 0, lo, hi, count, rng,
                                 max(1024, 4 * count), max_draws)
    return points


def distinct(counterexamples: list, width: np.ndarray, tol: float = 1e-6) -> list:
    """Counterexamples sorted by c, dropping those within tol * box width of a better one."""
    kept: list = []
    for ce in sorted(counterexamples, key=lambda ce: ce.c):
        x = np.asarray(ce.x)
        if all(np.any(np.abs(x - np.asarray(k.x)) > tol * width) for k in kept):
            kept.append(ce)
    return kept


def _push_inside(barrier: Barrier, x: np.ndarray, steps: int = 4) -> np.ndarray:
    """Newton steps on h_theta toward a tiny positive value: IPOPT may stop a hair outside C."""
    system = barrier.system
    evaluator = FastEvaluator(barrier, threads=1)
    for _ in range(steps):
        ev = evaluator.evaluate(x[None, :], keep=("h_theta", "grad"))
        h, g = float(ev["h_theta"][0]), ev["grad"][0]
        if h >= 0:
            break
        with np.errstate(over="ignore", invalid="ignore"):  # an overflowing gradient ends the steps below
            norm2 = float(g @ g)
            if not np.isfinite(norm2) or norm2 == 0:
                break
            target = 1e-12 * max(1.0, abs(h))
            step = x + (target - h) / norm2 * g
        if not np.all(np.isfinite(step)):
            break
        x = np.clip(step, system.lo, system.hi)
    return x


def start_points(barrier, starts: int, seed_points, rng: np.random.Generator,
                 seed_share: float = 0.5) -> tuple[np.ndarray, int]:
    """The NLP's start points and how many are seeds: ``seed_share`` of them from the finite seed points
    (clipped to X, as far as there are), the rest random points of C from ``rng`` (points of X where C is tiny)."""
    system = barrier.system
    seeds = np.zeros((0, system.n)) if seed_points is None else np.atleast_2d(np.asarray(seed_points, dtype=float))
    seeds = seeds[np.all(np.isfinite(seeds), axis=1)] if len(seeds) else seeds
    n_seed = min(len(seeds), int(starts * float(seed_share)) if starts > 1 else starts)
    random_pts = sample_c(barrier, rng, starts - n_seed)
    if len(random_pts) < starts - n_seed:  # C is empty or tiny: fill with points of X
        random_pts = np.vstack([random_pts, system.sample_box(rng, starts - n_seed - len(random_pts))])
    x0s = np.vstack([np.clip(seeds[:n_seed], system.lo, system.hi), random_pts]) if n_seed else random_pts
    return x0s, n_seed


def falsify(
    barrier: Barrier,
    margin: float = 0.0,
    starts: int = 100,
    seed_points: np.ndarray | None = None,
    seed: int = 0,
    max_iter: int = 200,
    seed_share: float = 0.5,
) -> CheckResult:
    """Multi-start IPOPT search for min c over C; counterexamples are re-checked with the barrier's own evaluation.

    ``seed_share`` of the starts come from ``seed_points`` (as far as there are), the rest are random points of C.
    """
    t0 = time.perf_counter()
    system = barrier.system
    starts = int(starts)
    if starts < 0:
        raise ValueError("the number of NLP starts must be >= 0")
    if starts == 0:
        return CheckResult("nlp", "skipped", "no NLP starts requested", time.perf_counter() - t0, {"starts": 0})
    rng = np.random.default_rng(seed)
    build0 = time.perf_counter()
    solver = get_solver(barrier, max_iter)
    build_seconds = time.perf_counter() - build0
    p = barrier_parameters(barrier)
    x0s, n_seed = start_points(barrier, starts, seed_points, rng, seed_share)
    c0 = FastEvaluator(barrier).evaluate(x0s, keep=())["c"]
    failed, statuses = 0, {}
    best_t, best_x = np.inf, None
    candidates = []
    solve0 = time.perf_counter()
    for x0, c_start in zip(x0s, c0):
        ok, status, x, t = solver.solve(x0, float(c_start) if np.isfinite(c_start) else 0.0, p)
        statuses[status] = statuses.get(status, 0) + 1
        if not ok:
            failed += 1
        # A failed solve can still end at a violating point; the re-check decides.
        if np.isfinite(t) and t < margin:
            candidates.append(x)
        if ok and np.isfinite(t) and t < best_t:
            best_t, best_x = t, x
    solve_seconds = time.perf_counter() - solve0
    points = [_push_inside(barrier, np.clip(x, system.lo, system.hi)) for x in candidates]
    counterexamples = recheck(barrier, np.array(points), margin, "nlp") if points else []
    counterexamples = distinct(counterexamples, system.hi - system.lo)
    figures = {
        "starts": len(x0s),
        "seeded_starts": int(n_seed),
        "failed_solves": failed,
        "return_statuses": statuses,
        "best_t": float(best_t) if np.isfinite(best_t) else None,
        "best_x": best_x.tolist() if best_x is not None else None,
        "candidates": len(candidates),
        "rechecked": len(counterexamples),
        "seconds_per_start": solve_seconds / max(1, len(x0s)),
        "build_seconds": build_seconds,
        "margin": float(margin),
    }
    if counterexamples:
        status = "failed"
        summary = (
            f"{len(candidates)} of {len(x0s)} starts end below the margin; {len(counterexamples)} distinct re-checked counterexamples, "
            f"worst c = {counterexamples[0].c:.4g}"
        )
    elif failed == len(x0s):
        status = "inconclusive"
        summary = f"all {failed} IPOPT solves failed"
    else:
        status = "passed"
        summary = f"no counterexample from {len(x0s)} starts ({failed} failed solves); best t* = {best_t:.4g}"
    return CheckResult("nlp", status, summary, time.perf_counter() - t0, figures, counterexamples[:100])
