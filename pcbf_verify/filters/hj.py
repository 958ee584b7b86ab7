"""Least-restrictive filter from a value function on a grid (HJ reachability), and an exact test value.

The filter applies u_des while V(x) > eps and otherwise the optimal vertex
argmax_v grad V(x) . (f(x) + g(x) v) (the f term does not depend on v).  V and
grad V are interpolated multilinearly on the grid; the gradient is taken on the
grid with second-order central differences.  Outside the grid V is unknown: the
filter reports ``outside`` and applies the optimal vertex at the nearest grid
point.  The ground-truth HJ module provides grids in the same form
(axes: list of 1-D increasing arrays, values: array of shape (len(a) for a in axes)).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from pcbf_verify.filters.base import FilterInputError, FilterResult, as_batch
from pcbf_verify.systems.periodic import wrap_periodic


class GridValueFilter:
    """Least-restrictive safety filter: u_des where V > eps, else the V-maximizing vertex."""

    name = "hj"

    def __init__(self, system, axes: list[np.ndarray], values: np.ndarray, eps: float = 0.0):
        axes = [np.asarray(a, dtype=float) for a in axes]
        values = np.asarray(values, dtype=float)
        if len(axes) != system.n:
            raise FilterInputError(f"{system.name} has {system.n} states but the grid has {len(axes)} axes")
        if values.shape != tuple(len(a) for a in axes):
            raise FilterInputError(f"values have shape {values.shape}, the axes need {tuple(len(a) for a in axes)}")
        if any(len(a) < 3 or np.any(np.diff(a) <= 0) for a in axes):
            raise FilterInputError("every grid axis needs at least 3 strictly increasing points")
        if not np.all(np.isfinite(values)):
            raise FilterInputError("the value function has NaN or inf entries")
        self.system, self.axes, self.values, self.eps = system, axes, values, float(eps)
        self.lo = np.array([a[0] for a in axes])
        self.hi = np.array([a[-1] for a in axes])
        self._v = RegularGridInterpolator(axes, values, bounds_error=False, fill_value=np.nan)
        grads = np.gradient(values, *axes, edge_order=2)
        grads = [grads] if system.n == 1 else grads
        self._g = [RegularGridInterpolator(axes, gi, bounds_error=False, fill_value=np.nan) for gi in grads]

    def _wrap(self, x: np.ndarray) -> np.ndarray:
        """Return x with periodic coordinates wrapped into the grid's range."""
        return wrap_periodic(x, self.system.periodic, self.lo, self.hi)

    def value(self, x: np.ndarray) -> np.ndarray:
        """Return V at states x (N, n); NaN outside the grid."""
        return self._v(self._wrap(np.atleast_2d(x)))

    def h(self, x: np.ndarray) -> np.ndarray:
        return self.value(x)

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """Return grad V (N, n), at the nearest grid point for states outside the grid."""
        z = np.clip(self._wrap(np.atleast_2d(x)), self.lo, self.hi)
        return np.stack([g(z) for g in self._g], axis=1)

    def switch_level(self, dt: float, factor: float = 1.5) -> float:
        """Return an eps for control period dt: factor * dt * the fastest decrease of V on the grid over U."""
        pts = np.stack([g.ravel() for g in np.meshgrid(*self.axes, indexing="ij")], axis=1)
        pts = pts[self._v(pts) >= 0]
        grad = self.gradient(pts)
        ev = self.system.evaluate(pts)
        lf = np.einsum("ni,ni->n", grad, ev["f"])
        lg = np.einsum("ni,nim->nm", grad, ev["g"])
        rate = np.max(-(lf[:, None] + lg @ self.system.inputs.vertices.T))
        return float(factor * dt * max(rate, 0.0))

    def optimal_input(self, x: np.ndarray) -> np.ndarray:
        """Return argmax over the vertices of U of grad V . g v (N, m)."""
        ev = self.system.evaluate(x)
        lg = np.einsum("ni,nim->nm", self.gradient(x), ev["g"])
        return self.system.inputs.max_linear(lg)[1]

    def __call__(self, x: np.ndarray, u_des: np.ndarray, t: float = 0.0) -> FilterResult:
        start = time.perf_counter()
        x, u_des = as_batch(x, u_des, self.system.n, self.system.m)
        v = self.value(x)
        use_opt = ~(v > self.eps)  # NaN (outside the grid) also takes the optimal input
        u = u_des.copy()
        if np.any(use_opt):
            u[use_opt] = self.optimal_input(x[use_opt])
        mode = np.where(use_opt, "backup", "nominal").astype(object)
        mode[~(v >= 0)] = "outside"
        per = (time.perf_counter() - start) / max(len(x), 1)
        return FilterResult(
            u=u, h_theta=v, feasible=v >= 0, solve_time=np.full(len(x), per), active=use_opt, mode=mode
        )


def braking_value(x: np.ndarray, L: float = 5.0, V: float = 5.0, a: float = 1.0) -> np.ndarray:
    """Return the exact viability value of the double integrator in the box |p| <= L, |v| <= V, |u| <= a.

    With l(x) = min(L - |p|, V - |v|) and V(x) = max_u min_t l(x(t)): full braking is
    optimal, |v| only decreases, and p moves monotonically to the stopping point
    s = p + v|v|/(2a), so V = min(L - |p|, L - |s|, V - |v|).  Its zero superlevel set is
    exactly the analytic kernel, and its maximizing action (grad V . g v) is braking.
    """
    x = np.atleast_2d(x)
    p, v = x[:, 0], x[:, 1]
    s = p + v * np.abs(v) / (2 * a)
    return np.minimum(np.minimum(L - np.abs(p), L - np.abs(s)), V - np.abs(v))


def braking_value_grid(system, points: int = 241) -> tuple[list[np.ndarray], np.ndarray]:
    """Return (axes, values) of ``braking_value`` on a grid over the double integrator's X."""
    if system.n != 2 or system.m != 1:
        raise FilterInputError("the braking value is for the double integrator (2 states, 1 input)")
    lo, hi = system.safe_set_bounds()
    a = float(system.inputs.hi[0])
    axes = [np.linspace(system.lo[i], system.hi[i], points) for i in range(2)]
    P, Vv = np.meshgrid(*axes, indexing="ij")
    vals = braking_value(np.stack([P.ravel(), Vv.ravel()], 1), L=float(hi[0]), V=float(hi[1]), a=a)
    return axes, vals.reshape(P.shape)
