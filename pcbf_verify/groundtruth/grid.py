"""The ground truth's grid: a value function V >= 0 exactly on the kernel, interpolated multilinearly, and its grid helpers."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy import ndimage

from pcbf_verify.errors import InputError
from pcbf_verify.systems.base import ControlAffineSystem
from pcbf_verify.systems.periodic import wrap_periodic

DEFAULT_MARGIN = 0.05  # grid padding beyond the safe-set box, as a fraction of its width per axis



class GroundTruthError(InputError):
    """A ground truth that cannot be computed for this system or set-up (the message says why and what to do)."""



# ----------------------------------------------------------------------------------------------------------------
# The grid value function and what it answers
# ----------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """The viability kernel K = {V >= 0} of a system's safe set, V given on a regular grid."""

    # One increasing, evenly spaced axis per state; periodic axes closed (end = start + period).
    axes: tuple[np.ndarray, ...]
    values: np.ndarray  # V at the nodes, shape tuple(len(a) for a in axes); >= 0 inside K
    source: str  # "analytic" | "hj"
    periodic: tuple[bool, ...]
    system: str = ""
    fingerprint: str = ""
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        axes = tuple(np.asarray(a, dtype=float) for a in self.axes)
        values = np.asarray(self.values, dtype=float)
        if values.shape != tuple(len(a) for a in axes):
            raise ValueError(f"values shape {values.shape} does not match the axes {[len(a) for a in axes]}")
        if any(len(a) < 2 or not np.all(np.diff(a) > 0) for a in axes):
            raise ValueError("every axis needs at least two increasing nodes")
        if len(self.periodic) != len(axes):
            raise ValueError("periodic needs one flag per axis")
        if self.source not in ("analytic", "hj"):
            raise ValueError(f"unknown ground-truth source '{self.source}'")
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "periodic", tuple(bool(p) for p in self.periodic))

    @property
    def n(self) -> int:
        return len(self.axes)

    @property
    def lo(self) -> np.ndarray:
        return np.array([a[0] for a in self.axes])

    @property
    def hi(self) -> np.ndarray:
        return np.array([a[-1] for a in self.axes])

    @property
    def spacing(self) -> np.ndarray:
        return np.array([(a[-1] - a[0]) / (len(a) - 1) for a in self.axes])

    def _wrap(self, x: np.ndarray) -> np.ndarray:
        """Points with periodic coordinates mapped into [lo, hi) of their axis."""
        return wrap_periodic(x, self.periodic, [a[0] for a in self.axes], [a[-1] for a in self.axes])

    def _points(self, x) -> np.ndarray:
        try:
            x = np.asarray(x, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"points must be numbers of shape (N, {self.n})") from None
        if x.ndim == 1 and x.size == self.n:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.n:
            raise InputError(f"points must have shape (N, {self.n}), got {np.shape(x)}")
        return self._wrap(x)

    def inside_grid(self, x) -> np.ndarray:
        """Boolean (N,): the point lies in the grid box (periodic axes always do)."""
        x = self._points(x)
        ok = np.all(np.isfinite(x), axis=1)
        for i, p in enumerate(self.periodic):
            if not p:
                ok &= (x[:, i] >= self.axes[i][0]) & (x[:, i] <= self.axes[i][-1])
        return ok

    def value(self, x) -> np.ndarray:
        """V at points (N, n), multilinear between nodes; outside the grid a negative continuation (see value_and_gradient)."""
        return self.value_and_gradient(x)[0]

    def value_and_gradient(self, x) -> tuple[np.ndarray, np.ndarray]:
        """V (N,) and its gradient (N, n) at points, both interpolated from the grid.

        The gradient is the central-difference gradient of the node values, interpolated
        the same way (smoother than differentiating the multilinear cells).  Outside the
        grid box V continues as V(nearest grid point) - distance to the box, which is
        negative because the grid's edge lies outside the safe set: outside the grid is
        outside the kernel, and the value stays finite for a filter.
        """
        x = self._points(x)
        finite = np.all(np.isfinite(x), axis=1)
        xs = np.where(finite[:, None], x, self.lo)
        clipped = np.clip(xs, self.lo, self.hi)
        value = _interpolate(self.axes, self.values, clipped)
        grads = self._node_gradients()
        grad = np.stack([_interpolate(self.axes, g, clipped) for g in grads], axis=1)
        offset = xs - clipped
        dist = np.linalg.norm(offset, axis=1)
        outside = dist > 0
        if np.any(outside):
            value = np.where(outside, value - dist, value)
            # d(-dist)/dx points back towards the grid box.
            unit = np.divide(offset, dist[:, None], out=np.zeros_like(offset), where=outside[:, None])
            grad = np.where(outside[:, None], grad - unit, grad)
        value = np.where(finite, value, -np.inf)
        grad = np.where(finite[:, None], grad, 0.0)
        return value, grad

    def _node_gradients(self) -> list[np.ndarray]:
        cached = self.__dict__.get("_grads")
        if cached is None:
            cached = []
            for i, axis in enumerate(self.axes):
                step = axis[1] - axis[0]
                if self.periodic[i]:
                    # Central difference across the seam: the closed axis repeats its first slice at the end.
                    open_values = np.take(self.values, np.arange(len(axis) - 1), axis=i)
                    g = (np.roll(open_values, -1, axis=i) - np.roll(open_values, 1, axis=i)) / (2 * step)
                    g = np.concatenate([g, np.take(g, [0], axis=i)], axis=i)
                else:
                    g = np.gradient(self.values, step, axis=i, edge_order=2)
                cached.append(g)
            object.__setattr__(self, "_grads", cached)
        return cached

    def contains(self, x) -> np.ndarray:
        """Boolean (N,): the point is in the kernel (interpolated V >= 0); points outside the grid are not."""
        x = self._points(x)
        inside = self.inside_grid(x)
        result = np.zeros(len(x), dtype=bool)
        if np.any(inside):
            result[inside] = _interpolate(self.axes, self.values, x[inside]) >= 0
        return result

    def area(self, subsamples: int | None = None) -> float:
        """Volume of K (area in 2-D): the multilinear interpolant's superlevel set, measured on sub-cells."""
        s = subsamples or (4 if self.n <= 2 else 2)
        fine = _cell_subsample(self.axes, self.values, s)
        cell = float(np.prod(self.spacing)) / s**self.n
        return float(np.count_nonzero(fine >= 0)) * cell

    def describe(self) -> dict:
        """JSON-able summary: source, grid, area and how it was computed."""
        return {
            "source": self.source,
            "system": self.system,
            "fingerprint": self.fingerprint,
            "grid_shape": [len(a) for a in self.axes],
            "grid_lo": self.lo.tolist(),
            "grid_hi": self.hi.tolist(),
            "periodic": list(self.periodic),
            "area": self.area(),
            **{k: v for k, v in self.info.items() if isinstance(v, (str, int, float, bool, type(None)))},
        }


def _interpolate(axes: tuple[np.ndarray, ...], values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Multilinear interpolation of node values at points x (N, n) inside the grid box."""
    n = len(axes)
    idx = []
    frac = []
    for i, axis in enumerate(axes):
        step = axis[1] - axis[0]
        pos = (x[:, i] - axis[0]) / step
        k = np.clip(np.floor(pos).astype(np.int64), 0, len(axis) - 2)
        idx.append(k)
        frac.append(np.clip(pos - k, 0.0, 1.0))
    out = np.zeros(len(x))
    for corner in itertools.product((0, 1), repeat=n):
        w = np.ones(len(x))
        sel = []
        for i, c in enumerate(corner):
            w = w * (frac[i] if c else 1.0 - frac[i])
            sel.append(idx[i] + c)
        out += w * values[tuple(sel)]
    return out


def _cell_subsample(axes: tuple[np.ndarray, ...], values: np.ndarray, s: int) -> np.ndarray:
    """The multilinear interpolant at s**n midpoints of every cell (tensor-product, axis by axis)."""
    out = values
    for i, axis in enumerate(axes):
        cells = len(axis) - 1
        pos = (np.arange(cells * s) + 0.5) / s  # in cell units
        k = np.minimum(np.floor(pos).astype(np.int64), cells - 1)
        t = pos - k
        lo = np.take(out, k, axis=i)
        hi = np.take(out, k + 1, axis=i)
        shape = [1] * out.ndim
        shape[i] = -1
        t = t.reshape(shape)
        out = lo * (1.0 - t) + hi * t
    return out


# ----------------------------------------------------------------------------------------------------------------
# Grids and signed distances
# ----------------------------------------------------------------------------------------------------------------


def grid_domain(system: ControlAffineSystem, margin: float = DEFAULT_MARGIN) -> tuple[np.ndarray, np.ndarray]:
    """The box the ground-truth grid spans: the safe-set box padded by ``margin`` of its width; periodic axes span X."""
    lo, hi = system.safe_set_bounds()
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    width = hi - lo
    lo, hi = lo - margin * width, hi + margin * width
    for i, p in enumerate(system.periodic):
        if p:
            lo[i], hi[i] = system.state_lo[i], system.state_hi[i]
    return lo, hi


MAX_GRID_NODES = 10_000_000  # 3162 per axis in 2-D, 215 in 3-D: far above the defaults (241^2, 61^3)


def check_resolution(system: ControlAffineSystem, resolution) -> tuple[int, ...]:
    if isinstance(resolution, (int, np.integer)):
        resolution = (int(resolution),) * system.n
    try:
        res = tuple(int(r) for r in resolution)
    except (TypeError, ValueError):
        raise InputError(f"resolution must be an integer or one integer per state, got {resolution!r}") from None
    if len(res) != system.n:
        raise InputError(f"resolution needs {system.n} entries (one per state of '{system.name}'), got {len(res)}")
    if any(r < 8 for r in res):
        raise InputError(f"resolution {res} is too coarse: at least 8 nodes per axis")
    if math.prod(res) > MAX_GRID_NODES:
        raise InputError(f"resolution {'x'.join(map(str, res))} has {math.prod(res):.3g} nodes, more than the "
                         f"{MAX_GRID_NODES:.0e} a kernel grid holds (each is several float64 arrays in memory)")
    return res


def grid_axes(lo, hi, resolution, periodic) -> tuple[np.ndarray, ...]:
    """Closed axes: ``r`` nodes from lo to hi, or for a periodic axis ``r`` nodes over [lo, hi) plus hi."""
    axes = []
    for a, b, r, p in zip(lo, hi, resolution, periodic):
        axes.append(np.linspace(a, b, r + 1) if p else np.linspace(a, b, r))
    return tuple(axes)


def mesh_points(axes: tuple[np.ndarray, ...]) -> np.ndarray:
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))


def signed_distance(mask: np.ndarray, spacing, periodic=None) -> np.ndarray:
    """Signed Euclidean distance (> 0 inside) to the boundary of a boolean node mask; zero halfway between nodes.

    Periodic axes of the mask are open (no repeated slice); they wrap.
    """
    mask = np.asarray(mask, dtype=bool)
    spacing = np.asarray(spacing, dtype=float)
    periodic = tuple(periodic or (False,) * mask.ndim)
    pads = [(mask.shape[i] // 2, mask.shape[i] // 2) if p else (0, 0) for i, p in enumerate(periodic)]
    padded = np.pad(mask, pads, mode="wrap") if any(p for p in periodic) else mask
    if padded.all():
        d = np.full(padded.shape, np.inf)
    elif not padded.any():
        d = np.full(padded.shape, -np.inf)
    else:
        inside = ndimage.distance_transform_edt(padded, sampling=spacing)
        outside = ndimage.distance_transform_edt(~padded, sampling=spacing)
        # Each node's distance is to the nearest node of the other kind; the boundary sits halfway between.
        half = 0.5 * float(spacing.min())
        d = np.where(padded, inside - half, -(outside - half))
    crop = tuple(slice(a, a + mask.shape[i]) for i, (a, _) in enumerate(pads))
    d = d[crop]
    if np.isinf(d).any():
        # The set fills (or misses) the whole grid: a distance is undefined; use the grid's diagonal as its size.
        big = float(np.linalg.norm(spacing * np.array(mask.shape)))
        d = np.clip(d, -big, big)
    return d


def indicator_value(indicator: Callable, lo, hi, resolution, periodic, max_fine: int = 2_500_000) -> np.ndarray:
    """Signed distance to {indicator} at the nodes of the closed grid, computed on a finer grid for sub-cell accuracy."""
    n = len(resolution)
    cells = [r if p else r - 1 for r, p in zip(resolution, periodic)]  # intervals per axis
    refine = 1
    for r in (8, 6, 4, 3, 2):
        if math.prod(c * r + 1 for c in cells) <= max_fine:
            refine = r
            break
    fine_res = tuple(c * refine if p else c * refine + 1 for c, p in zip(cells, periodic))
    fine_axes = grid_axes(lo, hi, fine_res, periodic)
    # The periodic axes' closing node is dropped for the distance transform (it repeats node 0).
    open_axes = tuple(a[:-1] if p else a for a, p in zip(fine_axes, periodic))
    shape = tuple(len(a) for a in open_axes)
    mask = np.zeros(math.prod(shape), dtype=bool)
    points = mesh_points(open_axes)
    for start in range(0, len(points), 1_000_000):
        chunk = points[start : start + 1_000_000]
        mask[start : start + len(chunk)] = np.asarray(indicator(chunk), dtype=bool).reshape(-1)
    spacing = np.array([a[1] - a[0] for a in fine_axes])
    sd = signed_distance(mask.reshape(shape), spacing, periodic)
    take = tuple(slice(None, None, refine) for _ in range(n))
    coarse = sd[take]
    for i, p in enumerate(periodic):
        if p:
            coarse = np.concatenate([coarse, np.take(coarse, [0], axis=i)], axis=i)
    return coarse
