"""CBF-QP min-norm safety filter: min ||u - u_ref||^2 s.t. L_f h + L_g h u + alpha(h) >= margin, A u <= b.

The QP is built once in cvxpy with parameters (DPP) and re-solved with Clarabel
for every state.  For one input the feasible set is an interval and the QP is a
projection onto it: that closed form is the fast path and the QP's test oracle.

Feasibility is decided exactly, not from the solver's status: U is a polytope
and the constraint is affine in u, so a feasible u exists iff the best vertex
meets it, i.e. iff c(x) = max_v c_v(x) >= margin.

Outside C (h_theta < 0) the certificate says nothing; the result says so
(``feasible=False``, mode ``outside``).  The input there is, by default, still
the QP solution when the QP is feasible: it enforces hdot >= -alpha(h) > 0, the
exponential recovery of the lecture's appendix, with the least deviation.
``outside="vertex"`` applies the best vertex instead (fastest recovery).
Infeasible states always get the best vertex (the one maximizing L_f h + L_g h v).

Sampled data (``dt`` given).  A digital controller holds u for dt seconds, and
the continuous condition c_u(x) = L_f h + L_g h u + alpha(h) >= 0 met only at
the sampling instant does not keep C: along the held flow c_u drifts, and with
the constraint active (c_u = 0 at every sample) a steady drift rate -r makes h
settle near -r dt / (2 gamma) below 0, 1/(gamma dt) times one step's dip.  (The committed
pendulum report showed this: min h_theta = -0.0085, 4 x the old per-step
tolerance.)  With ``dt`` the filter enforces, besides c_u(x_k) >= margin,

    c_u(x_k) + kappa dt cdot_u(x_k) >= margin,   cdot_u = grad c_u . (f + g u),

the first-order Taylor bound of c_u at the end of the hold, so c_u >= margin
holds over the whole hold wherever cdot_u stays >= kappa cdot_u(x_k) on it
(for cdot_u <= 0; any non-negative drift is harmless).  By the comparison
lemma, c_u >= 0 on [t_k, t_k + dt] gives h(t) >= e^{-gamma (t - t_k)} h(x_k) >= 0.
kappa (``hold_factor``, default 2) absorbs the change of cdot_u within the hold: the
rate is measured at the sample only, so this is an estimate, not a proof.
cdot_u is exactly quadratic in u (p + q u + u' R u, from CasADi's symbolic
Hessian of the network), so for one input the tightened feasible set is a
union of intervals computed in closed form and the filter projects u_ref onto
it exactly; for several inputs a short sequence of QPs linearizes the
quadratic term and the result is re-checked exactly (``method="qp"`` takes that
path for one input too: the closed form is its oracle).  Where those fail, the
convex-concave procedure: psi's convex part replaced by its tangent, a concave
lower bound that is exact at the iterate, so every iterate meets psi for real;
from the best of U's vertices, its centre and fixed interior points it first raises
min(c_u, psi) over U (Clarabel, a second-order cone), then, once that is >= margin,
moves toward u_ref while staying feasible (a local solution: psi is indefinite).
The linearization over-estimates psi where it curves down, so the sequential QPs
stop on infeasible tangent points where feasible inputs exist (the quadrotor's
flight: 12 of 20 first failures).  When no input meets both constraints the input
maximizing the smaller of the two is applied (``mode="infeasible"``; for one input
over all of U, else the convex-concave ascent's point, never worse than U's best vertex).
"""

from __future__ import annotations

import functools
import time

import casadi as ca
import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sparse

from pcbf_verify.filters.base import FilterInputError, FilterResult, as_batch
from pcbf_verify.filters.lie import LieEvaluator, barrier_expression, polytope_interval

_ACCEPTED = ("optimal", "optimal_inaccurate")


class CBFQP:
    """Min-norm CBF filter over a barrier with the numpy API; ``method`` is auto | closed_form | qp.

    Its seven settings are keyword options with defaults (how to solve, what to do outside C, the
    sampled-data hold); each is documented where it is read.
    """

    name = "cbf_qp"

    def __init__(
        self, barrier, margin: float = 0.0, method: str = "auto", tol: float = 1e-7, outside: str = "qp",
        qp_backend: str = "clarabel", dt: float | None = None, hold_factor: float = 2.0,
    ):
        if method not in ("auto", "closed_form", "qp"):
            raise FilterInputError(f"unknown method '{method}' (auto, closed_form, qp)")
        if outside not in ("qp", "vertex"):
            raise FilterInputError(f"unknown outside policy '{outside}' (qp, vertex)")
        self.outside = outside
        if qp_backend not in ("cvxpy", "clarabel"):
            raise FilterInputError(f"unknown QP backend '{qp_backend}' (cvxpy, clarabel)")
        self.qp_backend = qp_backend
        self.barrier = barrier
        self.system = barrier.system
        self.margin = float(margin)
        self.tol = float(tol)
        m = self.system.m
        if method == "closed_form" and m != 1:
            raise FilterInputError(f"the closed form needs one input; {self.system.name} has {m}")
        self.method = ("closed_form" if m == 1 else "qp") if method == "auto" else method
        self.vertices = self.system.inputs.vertices
        # Where the sampled-data search starts when its sequential QPs fail: U's vertices, its centre and fixed
        # random convex combinations of the vertices (the same for every state and run).
        weights = np.random.default_rng(0).dirichlet(np.ones(len(self.vertices)), size=64)
        self._starts = np.vstack([self.vertices, self.vertices.mean(axis=0), weights @ self.vertices])
        self.lie = LieEvaluator(barrier)
        if m == 1:
            self.interval = polytope_interval(self.system.inputs.A, self.system.inputs.b)
        if dt is not None and not (np.isfinite(dt) and dt > 0):
            raise FilterInputError(f"the control period dt must be a finite number > 0, got {dt}")
        if not (np.isfinite(hold_factor) and hold_factor >= 1):
            raise FilterInputError(f"hold_factor must be a finite number >= 1, got {hold_factor}")
        # Only a sampled-data filter has ``dt``: simulate() then refuses another control period.
        if dt is not None:
            self.dt = float(dt)
        self.hold_factor = float(hold_factor)
        self._rate = self._build_rate() if dt is not None else None
        self._build_qp()

    def _build_rate(self) -> ca.Function:
        """Return x -> (h, L_f h, L_g h, p, q, R) with cdot_u = p + q u + u' R u the drift of c_u along the held flow."""
        system = self.system
        x, u = system.x, ca.SX.sym("u", system.m)
        h = barrier_expression(self.barrier)
        grad = ca.gradient(h, x)
        lf, lg = ca.dot(grad, system.f), ca.mtimes(grad.T, system.g)
        xdot = system.f + ca.mtimes(system.g, u)
        c_u = lf + ca.mtimes(lg, u) + self.barrier.alpha(h)
        cdot = ca.dot(ca.gradient(c_u, x), xdot)  # exactly quadratic in u (xdot and grad c_u are affine in u)
        zero = ca.DM.zeros(system.m)
        p = ca.substitute(cdot, u, zero)
        q = ca.substitute(ca.jacobian(cdot, u), u, zero)
        R = 0.5 * ca.substitute(ca.hessian(cdot, u)[0], u, zero)
        return ca.Function("cbf_rate", [x], [h, lf, lg, p, q, R])

    def _mapped(self, N: int) -> ca.Function:
        """Return the drift-rate function mapped over N states (cached: building a map costs more than a call)."""
        cache = self.__dict__.setdefault("_maps", {})
        if N not in cache:
            if len(cache) > 8:
                cache.clear()
            cache[N] = self._rate.map(N)
        return cache[N]

    @property
    def sampled(self) -> bool:
        """Return whether the filter tightens its constraint for a zero-order hold of period dt."""
        return self._rate is not None

    def _build_qp(self) -> None:
        m = self.system.m
        self.u = cp.Variable(m, name="u")
        self.u_ref = cp.Parameter(m, name="u_ref")
        self.lg = cp.Parameter(m, name="Lg_h")
        self.a = cp.Parameter(name="Lf_h_plus_alpha")  # L_f h + alpha(h) - margin
        constraints = [self.a + self.lg @ self.u >= 0, self.system.inputs.A @ self.u <= self.system.inputs.b]
        self.problem = cp.Problem(cp.Minimize(cp.sum_squares(self.u - self.u_ref)), constraints)
        # DPP means cvxpy compiles the problem once and only swaps parameter values.
        assert self.problem.is_dpp(), "CBF-QP must be DPP so it is compiled only once"
        # The same QP in Clarabel's own form (A u + s = b, s >= 0), for the direct backend:
        # cvxpy's re-stuffing of parameters costs milliseconds, Clarabel's solve tens of microseconds.
        self._P = sparse.csc_matrix(2.0 * np.eye(m))
        self._P_ascent = sparse.csc_matrix(np.diag([2e-6] * m + [0.0]))  # the convex-concave ascent's (u, t)
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        self._cone = [clarabel.NonnegativeConeT(1 + len(self.system.inputs.b))]

    # --- pieces -----------------------------------------------------------------

    def constraint_data(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return h_theta (N,), a = L_f h + alpha(h) - margin (N,) and L_g h (N, m)."""
        h, lf, lg = self.lie(x)
        return h, lf + self.barrier.alpha(h) - self.margin, lg

    def best_vertex(self, a: np.ndarray, lg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return max_v (a + L_g v) (N,) and the maximizing vertex (N, m)."""
        values = a[:, None] + lg @ self.vertices.T
        k = np.argmax(values, axis=1)
        return values[np.arange(len(a)), k], self.vertices[k]

    def closed_form(self, a: np.ndarray, lg: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
        """Return the one-input QP solution: u_ref projected onto {a + b u >= 0} intersected with [lo, hi]."""
        lo, hi = self.interval
        b = lg[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = -a / b
        left = np.where(b > 0, np.maximum(lo, bound), lo)
        right = np.where(b < 0, np.minimum(hi, bound), hi)
        # np.clip with left > right (one ulp after rounding) returns right, a vertex that meets the constraint.
        return np.minimum(np.maximum(u_ref[:, 0], left), right)[:, None]

    def solve_qp(self, a: float, lg: np.ndarray, u_ref: np.ndarray) -> tuple[np.ndarray | None, str]:
        """Return the Clarabel solution (or None) and the solver status for one state."""
        if self.qp_backend == "clarabel":
            return self._solve_clarabel(a, lg, u_ref)
        self.a.value = float(a)
        self.lg.value = np.asarray(lg, dtype=float)
        self.u_ref.value = np.asarray(u_ref, dtype=float)
        try:
            self.problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as exc:
            return None, f"solver error: {exc}"
        status = str(self.problem.status)
        if status not in _ACCEPTED or self.u.value is None:
            return None, status
        return np.array(self.u.value, dtype=float), status

    def _solve_clarabel(self, a, lg: np.ndarray, u_ref: np.ndarray) -> tuple[np.ndarray | None, str]:
        """Return the solution of the same QP through Clarabel's native API (or None) and its status.

        ``a`` (k,) and ``lg`` (k, m) may hold several constraints a_i + lg_i u >= 0 (the sampled-data rows).
        """
        a = np.atleast_1d(np.asarray(a, dtype=float))
        lg = np.asarray(lg, dtype=float).reshape(len(a), self.system.m)
        A = dense_csc(np.vstack([-lg, self.system.inputs.A]))
        b = np.concatenate([a, self.system.inputs.b])
        q = -2.0 * np.asarray(u_ref, dtype=float)
        cone = self._cone if len(a) == 1 else [clarabel.NonnegativeConeT(len(a) + len(self.system.inputs.b))]
        sol = clarabel.DefaultSolver(self._P, q, A, b, cone, self._settings).solve()
        status = str(sol.status)
        if status not in ("Solved", "AlmostSolved"):
            return None, status.lower()
        return np.array(sol.x, dtype=float), status.lower()

    # --- the sampled-data constraint ---------------------------------------------

    def sampled_data(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        """Return h (N,), a (N,), L_g h (N, m) and the tightened psi(u) = A2 + B2 u + u' C2 u: A2 (N,), B2 (N, m), C2 (N, m, m)."""
        if self._rate is None:
            raise FilterInputError("sampled_data needs a CBFQP built with dt (the control period)")
        x = np.asarray(x, dtype=float).reshape(-1, self.system.n)
        if not np.all(np.isfinite(x)):
            raise FilterInputError("state contains NaN or inf; the filter needs finite states")
        N, m = len(x), self.system.m
        # One call of the mapped function for the whole batch (columns = states).
        fn = self._rate if N == 1 else self._mapped(N)
        out = [np.asarray(v, dtype=float) for v in fn(x.T)]
        h, lf, p = out[0].reshape(N), out[1].reshape(N), out[3].reshape(N)
        lg = out[2].reshape(m, N, order="F").T if N > 1 else out[2].reshape(1, m)
        q = out[4].reshape(m, N, order="F").T if N > 1 else out[4].reshape(1, m)
        # map stacks the (m, m) blocks side by side: (m, m N).
        R = out[5].reshape(m, N, m).transpose(1, 0, 2) if N > 1 else out[5].reshape(1, m, m)
        a = lf + self.barrier.alpha(h) - self.margin
        w = self.hold_factor * self.dt
        return h, a, lg, a + w * p, lg + w * q, w * R

    def project_1d(self, a: float, b: float, A2: float, B2: float, C2: float, u_ref: float) -> tuple[float, bool]:
        """Return the point of {u in U : a + b u >= 0, A2 + B2 u + C2 u^2 >= 0} nearest u_ref and True, or the maximizer of the smaller constraint over U and False."""
        lo, hi = self.interval

        def g(u):
            return min(a + b * u, A2 + B2 * u + C2 * u * u)

        def roots(c2, c1, c0):
            # Real roots of c2 u^2 + c1 u + c0 (a line when c2 is negligible), by the cancellation-free formula.
            if abs(c2) <= 1e-14 * (abs(c1) + abs(c0)):
                return [-c0 / c1] if c1 != 0 else []
            disc = c1 * c1 - 4 * c2 * c0
            if disc < 0:
                return []
            s = -0.5 * (c1 + np.copysign(np.sqrt(disc), c1))
            return [s / c2] + ([c0 / s] if s != 0 else [])

        points = [lo, hi] + ([-a / b] if b != 0 else []) + roots(C2, B2, A2)
        points = sorted({float(np.clip(p, lo, hi)) for p in points if np.isfinite(p)})
        umax = max(abs(lo), abs(hi))
        tol = self.tol * (1 + abs(a) + abs(A2) + (abs(b) + abs(B2)) * umax + abs(C2) * umax**2)
        ref = float(np.clip(u_ref, lo, hi))
        if g(ref) >= 0:
            return ref, True
        # The feasible set is a union of closed intervals whose ends are among ``points``.
        feasible = [p for p in points if g(p) >= -tol]
        feasible += [0.5 * (p0 + p1) for p0, p1 in zip(points[:-1], points[1:]) if g(0.5 * (p0 + p1)) >= 0]
        if feasible:
            return min(feasible, key=lambda p: (abs(p - ref), p)), True
        # max of min(linear, quadratic) on [lo, hi]: at an end, the quadratic's vertex or a crossing.
        cands = points + roots(C2, B2 - b, A2 - a) + ([-B2 / (2 * C2)] if C2 != 0 else [])
        cands = [float(np.clip(p, lo, hi)) for p in cands if np.isfinite(p)]
        return max(cands, key=g), False

    def _solve_sampled(self, a: float, lg: np.ndarray, A2: float, B2: np.ndarray, C2: np.ndarray,
                       u_ref: np.ndarray) -> tuple[np.ndarray, str]:
        """Return the input for one state under the sampled-data constraint and its mode (nominal or infeasible)."""
        if self.method == "closed_form":
            u, ok = self.project_1d(a, lg[0], A2, B2[0], C2[0, 0], u_ref[0])
            return np.array([u]), "nominal" if ok else "infeasible"
        if not (np.isfinite(a) and np.isfinite(A2) and np.all(np.isfinite(lg)) and np.all(np.isfinite(B2))
                and np.all(np.isfinite(C2))):  # the barrier's derivatives overflowed at this state: nothing to solve
            return self.vertices[0], "infeasible"
        psi = ConcaveSplit(A2, B2, C2)
        u, met = self.sequential_qps(a, lg, psi, u_ref)
        if met:
            return u, "nominal"
        # The linearization overestimates psi where it curves down and the iterates can cycle; the
        # convex-concave rounds below keep psi's concave part exactly, so each iterate meets psi for real.
        inputs = self.system.inputs
        candidates = np.vstack([self._starts] + [p[None, :] for p in (u_ref, u) if inputs.contains(p[None, :])[0]])
        scores = np.minimum(a + candidates @ lg, psi.values(candidates))
        best = candidates[int(np.argmax(scores))]
        if not self.meets_sampled(a, lg, psi, best):
            best = self._most_feasible(a, lg, psi, best)
        if not self.meets_sampled(a, lg, psi, best):
            return best, "infeasible"
        return self._nearest_feasible(a, lg, psi, best, u_ref), "nominal"

    def meets_sampled(self, a: float, lg: np.ndarray, psi: "ConcaveSplit", u: np.ndarray) -> bool:
        """Whether u is in U and meets c_u >= margin and psi(u) >= margin (a and psi carry the margin), to rounding."""
        scale = 1 + abs(a) + abs(psi.A2) + float((np.abs(lg) + np.abs(psi.B2)) @ np.abs(u)) \
            + float(np.abs(u) @ np.abs(psi.C) @ np.abs(u))
        in_u = np.all(self.system.inputs.A @ u <= self.system.inputs.b + self.tol)
        return bool(in_u and a + lg @ u >= -self.tol * scale and psi.value(u) >= -self.tol * scale)

    def sequential_qps(self, a: float, lg: np.ndarray, psi: "ConcaveSplit", u_ref: np.ndarray):
        """Up to 6 Clarabel QPs with psi linearized at the last iterate; return (u, True) once one meets both, else
        (the last iterate, False)."""
        u = u_ref
        for _ in range(6):
            slope = psi.B2 + 2 * psi.C @ u
            sol, _status = self._solve_clarabel([a, psi.value(u) - slope @ u], np.vstack([lg, slope]), u_ref)
            if sol is None:
                break
            if self.meets_sampled(a, lg, psi, sol):
                return sol, True
            u = sol
        return u, False

    def _ccp_solve(self, a: float, lg: np.ndarray, piece: "ConcaveSplit", at: np.ndarray, u_ref: np.ndarray | None):
        """One convex-concave round at ``at``: psi's convex part replaced by its tangent (a lower bound of psi).

        ``u_ref`` None: maximize t subject to c_u >= t and the bound >= t (the most feasible input); else the nearest
        input to u_ref with c_u >= 0 and the bound >= 0.  Return u or None.  Variables (u, t), Clarabel's form
        A z + s = b: the non-negative rows, then a second-order cone ||L u||^2 <= w as (w + 1, w - 1, 2 L u).
        """
        m = self.system.m
        inputs = self.system.inputs
        free = u_ref is None
        w0, wu = piece.tangent(at)  # the bound is w0 + wu u - ||L u||^2
        t_col = np.array([[-1.0]]) if free else np.zeros((1, 1))  # the rows' - t (nothing when t is fixed at 0)
        rows = [np.hstack([-lg[None, :], -t_col]), np.hstack([inputs.A, np.zeros((len(inputs.b), 1))])]
        rhs = [np.array([a]), inputs.b]
        L = piece.L
        if len(L):
            lin = np.hstack([-wu[None, :], -t_col])
            rows += [lin, lin, np.hstack([-2.0 * L, np.zeros((len(L), 1))])]
            rhs += [np.array([w0 + 1.0, w0 - 1.0]), np.zeros(len(L))]
            cones = [clarabel.NonnegativeConeT(1 + len(inputs.b)), clarabel.SecondOrderConeT(2 + len(L))]
        else:
            rows.append(np.hstack([-wu[None, :], -t_col]))
            rhs.append(np.array([w0]))
            cones = [clarabel.NonnegativeConeT(2 + len(inputs.b))]
        A = np.vstack(rows)
        if free:  # maximize t, with a small pull toward ``at`` so the solution is unique
            P = self._P_ascent
            q = np.concatenate([-2e-6 * at, [-1.0]])
        else:  # t is not a variable: drop its column
            A = A[:, :m]
            P = self._P
            q = -2.0 * np.asarray(u_ref, dtype=float)
        sol = clarabel.DefaultSolver(P, q, dense_csc(A), np.concatenate(rhs), cones, self._settings).solve()
        if str(sol.status) not in ("Solved", "AlmostSolved"):
            return None
        return np.array(sol.x[:m], dtype=float)

    def _most_feasible(self, a, lg, piece: "ConcaveSplit", start: np.ndarray, rounds: int = 8) -> np.ndarray:
        """Raise min(c_u, psi(u)) over U from ``start`` by convex-concave rounds (each one can only raise it)."""
        best, score = start, piece.worst(a, lg, start)
        for _ in range(rounds):
            u = self._ccp_solve(a, lg, piece, best, None)
            if u is None:
                break
            new = piece.worst(a, lg, u)
            if new <= score + 1e-9 * (1 + abs(score)):
                break
            best, score = u, new
            if score >= 0:
                break
        return best

    def _nearest_feasible(self, a, lg, piece: "ConcaveSplit", start: np.ndarray, u_ref, rounds: int = 8):
        """From a feasible ``start``, move toward u_ref by convex-concave rounds; every iterate stays feasible."""
        best = start
        for _ in range(rounds):
            u = self._ccp_solve(a, lg, piece, best, u_ref)
            if u is None or not self.meets_sampled(a, lg, piece, u):
                break
            moved = np.linalg.norm(u - best)
            best = u
            if moved <= 1e-7 * (1 + np.linalg.norm(u)):
                break
        return best

    def _call_sampled(self, x: np.ndarray, u_des: np.ndarray) -> FilterResult:
        """Filter a batch under the sampled-data constraint (see the module docstring)."""
        start = time.perf_counter()
        h, a, lg, A2, B2, C2 = self.sampled_data(x)
        N = len(x)
        times = np.full(N, (time.perf_counter() - start) / max(N, 1))
        u = np.empty((N, self.system.m))
        mode = np.full(N, "nominal", dtype=object)
        for i in range(N):
            t0 = time.perf_counter()
            u[i], mode[i] = self._solve_sampled(a[i], lg[i], A2[i], B2[i], C2[i], u_des[i])
            times[i] += time.perf_counter() - t0
        solvable = mode != "infeasible"
        inside = h >= 0
        if self.outside == "vertex":
            _, vertex = self.best_vertex(a, lg)
            u = np.where((~inside & solvable)[:, None], vertex, u)
        admissible = self._admissible_reference(u_des)
        active = np.linalg.norm(u - admissible, axis=1) > 1e-6 * (1 + np.linalg.norm(admissible, axis=1))
        mode[(mode == "nominal") & active] = "active"
        mode[~inside & solvable] = "outside"
        return FilterResult(u=u, h_theta=h, feasible=inside & solvable, solve_time=times, active=active, mode=mode)

    # --- the filter -------------------------------------------------------------

    def __call__(self, x: np.ndarray, u_des: np.ndarray, t: float = 0.0) -> FilterResult:
        """Filter a batch of states x (N, n) with desired inputs u_des (N, m)."""
        start = time.perf_counter()
        x, u_des = as_batch(x, u_des, self.system.n, self.system.m)
        if self._rate is not None:
            return self._call_sampled(x, u_des)
        N = len(x)
        h, a, lg = self.constraint_data(x)
        c, vertex = self.best_vertex(a, lg)
        solvable = c >= 0
        shared = (time.perf_counter() - start) / max(N, 1)
        times = np.full(N, shared)
        mode = np.full(N, "nominal", dtype=object)
        if self.method == "closed_form":
            t0 = time.perf_counter()
            u = self.closed_form(a, lg, u_des)
            times += (time.perf_counter() - t0) / max(N, 1)
        else:
            u = np.empty((N, self.system.m))
            for i in range(N):
                t0 = time.perf_counter()
                sol = None
                if solvable[i]:
                    sol, _status = self.solve_qp(a[i], lg[i], u_des[i])
                    if sol is not None and not self._meets(sol, a[i], lg[i]):
                        sol = None
                    if sol is None:
                        mode[i] = "fallback"  # solver failed although a vertex is feasible: use it, say so
                u[i] = sol if sol is not None else vertex[i]
                times[i] += time.perf_counter() - t0
        inside = h >= 0
        use_vertex = ~solvable | (~inside if self.outside == "vertex" else False)
        u = np.where(use_vertex[:, None], vertex, u)
        admissible = self._admissible_reference(u_des)
        # 1e-6: Clarabel meets its constraints to ~1e-8, so smaller changes are solver noise, not the filter.
        active = np.linalg.norm(u - admissible, axis=1) > 1e-6 * (1 + np.linalg.norm(admissible, axis=1))
        mode[(mode == "nominal") & active] = "active"
        mode[~inside] = "outside"
        mode[~solvable] = "infeasible"
        return FilterResult(u=u, h_theta=h, feasible=inside & solvable, solve_time=times, active=active, mode=mode)

    def _meets(self, u: np.ndarray, a: float, lg: np.ndarray) -> bool:
        scale = 1 + abs(a) + float(np.abs(lg) @ np.abs(u))
        in_u = np.all(self.system.inputs.A @ u <= self.system.inputs.b + self.tol)
        return bool(in_u and a + lg @ u >= -self.tol * scale)

    def _admissible_reference(self, u_des: np.ndarray) -> np.ndarray:
        """Return u_des moved into U (the input the filter would give without the CBF constraint)."""
        inputs = self.system.inputs
        if inputs.is_box:
            return np.clip(u_des, inputs.lo, inputs.hi)
        if self.system.m == 1:
            return np.clip(u_des, *self.interval)
        inside = inputs.contains(u_des)
        out = u_des.copy()
        if np.any(~inside):
            # Projection onto a general polytope is itself a QP; solve it without the CBF constraint.
            proj = cp.Variable(self.system.m)
            ref = cp.Parameter(self.system.m)
            prob = cp.Problem(cp.Minimize(cp.sum_squares(proj - ref)), [inputs.A @ proj <= inputs.b])
            for i in np.flatnonzero(~inside):
                ref.value = u_des[i]
                prob.solve(solver=cp.CLARABEL)
                out[i] = proj.value
        return out


def dense_csc(M: np.ndarray) -> sparse.csc_matrix:
    """``sparse.csc_matrix(M)`` for a small dense M, built directly: the same entries, zeros dropped, in the same
    order (so Clarabel sees the same matrix), without scipy's general conversion, which costs more than the solve."""
    nonzero = M.T != 0  # column by column, rows in order: CSC's layout
    indptr = np.concatenate([[0], np.cumsum(nonzero.sum(axis=1))])
    return sparse.csc_matrix((M.T[nonzero], np.nonzero(nonzero)[1], indptr), shape=M.shape)


class ConcaveSplit:
    """psi(u) = A2 + B2 u + u' C u split as C = C+ + C- (eigenvalues' signs): u' C+ u is convex, u' C- u concave.

    Its tangent at a point replaces the convex part by its tangent plane, a lower bound of psi that is exact there
    and concave (w0 + wu u - ||L u||^2, L' L = -C-): the convex-concave procedure's step (Lipp and Boyd, 2016).
    """

    def __init__(self, A2: float, B2: np.ndarray, C2: np.ndarray):
        self.A2, self.B2, self.C = float(A2), np.asarray(B2, dtype=float), 0.5 * (C2 + C2.T)

    @functools.cached_property
    def _split(self) -> tuple[np.ndarray, np.ndarray]:
        """(L, C+): L' L = -C- (k rows, k the number of negative eigenvalues); computed only when a tangent is asked."""
        lam, V = np.linalg.eigh(self.C)
        neg, pos = lam < 0, lam > 0
        return np.sqrt(-lam[neg])[:, None] * V[:, neg].T, (V[:, pos] * lam[pos]) @ V[:, pos].T

    @property
    def L(self) -> np.ndarray:
        return self._split[0]

    def value(self, u: np.ndarray) -> float:
        return float(self.A2 + self.B2 @ u + u @ self.C @ u)

    def values(self, U: np.ndarray) -> np.ndarray:
        return self.A2 + U @ self.B2 + np.einsum("ni,ij,nj->n", U, self.C, U)

    def worst(self, a: float, lg: np.ndarray, u: np.ndarray) -> float:
        """min(c_u, psi(u)) with c_u = a + lg u: what the search raises, >= 0 (the margin is in a and A2) where u meets both."""
        return min(float(a + lg @ u), self.value(u))

    def tangent(self, at: np.ndarray) -> tuple[float, np.ndarray]:
        """(w0, wu): the lower bound at ``at`` is w0 + wu u - ||L u||^2."""
        Cp = self._split[1]
        return self.A2 - float(at @ Cp @ at), self.B2 + 2.0 * Cp @ at
