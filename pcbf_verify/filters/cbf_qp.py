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
"""

from __future__ import annotations

import time

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sparse

from pcbf_verify.filters.base import FilterInputError, FilterResult, as_batch
from pcbf_verify.filters.lie import LieEvaluator, polytope_interval

_ACCEPTED = ("optimal", "optimal_inaccurate")


class CBFQP:
    """Min-norm CBF filter over a barrier with the numpy API; ``method`` is auto | closed_form | qp."""

    name = "cbf_qp"

    def __init__(
        self, barrier, margin: float = 0.0, method: str = "auto", tol: float = 1e-7, outside: str = "qp",
        qp_backend: str = "clarabel",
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
        self.lie = LieEvaluator(barrier)
        if m == 1:
            self.interval = polytope_interval(self.system.inputs.A, self.system.inputs.b)
        self._build_qp()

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

    def _solve_clarabel(self, a: float, lg: np.ndarray, u_ref: np.ndarray) -> tuple[np.ndarray | None, str]:
        """Return the solution of the same QP through Clarabel's native API (or None) and its status."""
        A = sparse.csc_matrix(np.vstack([-np.asarray(lg, dtype=float)[None, :], self.system.inputs.A]))
        b = np.concatenate([[float(a)], self.system.inputs.b])
        q = -2.0 * np.asarray(u_ref, dtype=float)
        sol = clarabel.DefaultSolver(self._P, q, A, b, self._cone, self._settings).solve()
        status = str(sol.status)
        if status not in ("Solved", "AlmostSolved"):
            return None, status.lower()
        return np.array(sol.x, dtype=float), status.lower()

    # --- the filter -------------------------------------------------------------

    def __call__(self, x: np.ndarray, u_des: np.ndarray, t: float = 0.0) -> FilterResult:
        """Filter a batch of states x (N, n) with desired inputs u_des (N, m)."""
        start = time.perf_counter()
        x, u_des = as_batch(x, u_des, self.system.n, self.system.m)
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
