"""Dense float64 evaluation of c(x) on batches, and the dense-grid check.

The network's value and gradient are computed in matrix form (a forward pass and
one reverse sweep of matrix products, no torch autograd) and the system's f, g,
h, grad h through the CasADi graph walker, so a million points take about a
second.  Every violating point the grid reports is re-checked with the barrier's
own (torch) evaluation before it counts.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy import ndimage
from scipy.stats import qmc

from certify.results import CheckResult, Counterexample
from pcbf_verify.barrier import AnalyticBarrier, NeuralBarrier

Barrier = NeuralBarrier | AnalyticBarrier


def _tanh(a: np.ndarray) -> np.ndarray:
    """tanh as 2 / (1 + e^(-2a)) - 1 in place on one buffer: faster than np.tanh, error <= 3e-16.

    e^(-2a) overflows to inf for a < -354, which gives exactly -1: the overflow is harmless.
    """
    t = np.multiply(a, -2.0)
    with np.errstate(over="ignore"):
        np.exp(t, out=t)
    t += 1.0
    np.divide(2.0, t, out=t)
    t -= 1.0
    return t


def _act(name: str, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Activation value and derivative at pre-activations a."""
    if name == "tanh":
        z = _tanh(a)
        d = np.multiply(z, z)
        np.subtract(1.0, d, out=d)
        return z, d
    if name == "softplus":
        e = np.exp(-np.abs(a))
        z = np.maximum(a, 0.0) + np.log1p(e)
        s = np.where(a >= 0, 1.0 / (1.0 + e), e / (1.0 + e))  # sigmoid without overflow
        return z, s
    if name == "silu":
        s = 0.5 * (1.0 + _tanh(0.5 * a))
        return a * s, s * (1.0 + a * (1.0 - s))
    raise ValueError(f"unknown activation '{name}'")


class FastEvaluator:
    """Batched float64 evaluation of h_theta, grad h_theta and c_v for a fixed barrier."""

    def __init__(self, barrier: Barrier, chunk: int = 32768, threads: int | None = None):
        self.barrier = barrier
        self.system = barrier.system
        self.gamma = float(barrier.alpha.gamma)
        self.vertices = np.asarray(self.system.inputs.vertices, dtype=float)
        self.chunk = int(chunk)
        # numpy releases the GIL in ufuncs and BLAS, so chunks run side by side in threads.
        self.threads = threads or min(2, os.cpu_count() or 1)
        self.neural = isinstance(barrier, NeuralBarrier)
        if self.neural:
            self.layers = barrier.weights()
            self.activation = barrier.activation
            self.center = barrier.center.detach().numpy().copy()
            self.scale = barrier.scale.detach().numpy().copy()
            self.periodic = tuple(barrier.periodic)

    def _network(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """MLP output (N,) and its gradient in x (N, n)."""
        # Features x points layout (width, N): BLAS is far faster on W @ Z than on Z @ W.T here.
        xt = x.T
        rows = []
        for i, p in enumerate(self.periodic):
            if p:
                rows += [np.sin(xt[i]), np.cos(xt[i])]
            else:
                rows.append((xt[i] - self.center[i]) / self.scale[i])
        z = np.stack(rows, axis=0)
        derivs = []
        for W, b in self.layers[:-1]:
            a = W @ z
            a += b[:, None]
            z, d = _act(self.activation, a)
            derivs.append(d)
        W_last, b_last = self.layers[-1]
        out = (W_last @ z)[0] + b_last[0]
        # Reverse sweep: delta = d out / d (layer input), one matrix product per layer.
        delta = None
        for (W, _), d in zip(reversed(self.layers[:-1]), reversed(derivs)):
            if delta is None:
                d *= W_last.T
            else:
                d *= delta
            delta = W.T @ d
        if delta is None:  # no hidden layer: the network is affine in the features
            delta = np.broadcast_to(W_last.T, (W_last.shape[1], x.shape[0]))
        grad = np.empty_like(x)
        k = 0
        for i, p in enumerate(self.periodic):
            if p:
                grad[:, i] = delta[k] * np.cos(xt[i]) - delta[k + 1] * np.sin(xt[i])
                k += 2
            else:
                grad[:, i] = delta[k] / self.scale[i]
                k += 1
        return out, grad

    def _chunk(self, x: np.ndarray) -> dict[str, np.ndarray]:
        ev = self.system.evaluate(x)
        if self.neural:
            net, gnet = self._network(x)
            h_theta = ev["h"] - net * net
            grad = ev["grad_h"] - 2.0 * net[:, None] * gnet
        else:
            h_theta, grad = self.barrier._value_and_grad(x)
        lf = np.einsum("ni,ni->n", grad, ev["f"])
        lg = np.einsum("ni,nim->nm", grad, ev["g"])
        cv = lf[:, None] + lg @ self.vertices.T + self.gamma * h_theta[:, None]
        return {"h_theta": h_theta, "h": ev["h"], "grad": grad, "c_v": cv}

    def evaluate(self, x: np.ndarray, keep: tuple[str, ...] = ("h_theta", "h", "grad", "c_v")) -> dict[str, np.ndarray]:
        """h_theta (N,), h (N,), grad (N, n), c_v (N, k) and c (N,) at points x (N, n); only ``keep`` plus c."""
        x = np.asarray(x, dtype=float).reshape(-1, self.system.n)
        starts = range(0, len(x), self.chunk)

        def run(s: int) -> dict[str, np.ndarray]:
            with np.errstate(all="ignore"):
                part = self._chunk(x[s : s + self.chunk])
            part["c"] = part["c_v"].max(axis=1) if part["c_v"].shape[1] else np.full(len(part["h_theta"]), np.inf)
            return {k: v for k, v in part.items() if k in keep or k == "c"}

        if len(starts) > 1 and self.threads > 1:
            with ThreadPoolExecutor(self.threads) as pool:
                parts = list(pool.map(run, starts))
        else:
            parts = [run(s) for s in starts]
        if not parts:
            return {k: np.zeros((0,)) for k in (*keep, "c")}
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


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
    order = np.argsort(values)[: max(50 * count, 1000)]
    chosen: list[np.ndarray] = []
    for i in order:
        p = points[i]
        if all(np.any(np.abs(p - q) > min_dist) for q in chosen):
            chosen.append(p)
            if len(chosen) >= count:
                break
    return np.array(chosen)


def sampling_box(barrier: Barrier) -> tuple[np.ndarray, np.ndarray]:
    """A box that holds all of C: S's box (clipped to X) for h - MLP^2 <= h, else all of X."""
    system = barrier.system
    if not isinstance(barrier, NeuralBarrier):
        # An analytic h_theta is not below h: its set may reach outside S, so only X bounds it.
        return system.lo, system.hi
    lo, hi = system.safe_set_bounds()
    lo, hi = np.maximum(lo, system.lo), np.minimum(hi, system.hi)
    if np.any(lo >= hi):
        return system.lo, system.hi
    return lo, hi


def _grid_points(barrier: Barrier, resolution: int, max_points: int, seed: int):
    """Points to evaluate: a 2-D/3-D grid of cell centres (axes, cell volume) or quasi-random samples."""
    system = barrier.system
    n = system.n
    if n == 2:
        lo, hi = system.lo, system.hi
        per_axis = [int(resolution)] * 2
    else:
        lo, hi = sampling_box(barrier)
        per_axis = [max(2, int(np.floor(max_points ** (1.0 / 3.0) + 1e-9)))] * 3 if n == 3 else None
    if per_axis is not None:
        axes = [lo[i] + (np.arange(k) + 0.5) * (hi[i] - lo[i]) / k for i, k in enumerate(per_axis)]
        mesh = np.meshgrid(*axes, indexing="ij")
        points = np.stack([m.ravel() for m in mesh], axis=1)
        cell = float(np.prod((hi - lo) / np.array(per_axis)))
        return points, axes, cell, lo, hi
    sampler = qmc.Sobol(n, scramble=True, seed=seed)
    m = int(np.ceil(np.log2(max(2, max_points))))
    points = qmc.scale(sampler.random_base2(m)[:max_points], lo, hi)
    return points, None, float(np.prod(hi - lo)) / len(points), lo, hi


def grid_check(
    barrier: Barrier,
    margin: float = 0.0,
    resolution: int = 1000,
    max_points: int = 1_000_000,
    seed: int = 0,
    seeds_out: int = 50,
) -> CheckResult:
    """Dense evaluation of c on C: min margin, violating points and clusters, worst points, area and kernel coverage."""
    t0 = time.perf_counter()
    system = barrier.system
    if int(resolution) < 2 or int(max_points) < 1:
        raise ValueError("grid resolution must be >= 2 and max_points >= 1")
    points, axes, cell, lo, hi = _grid_points(barrier, int(resolution), int(max_points), seed)
    ev = FastEvaluator(barrier).evaluate(points, keep=("h_theta", "h"))
    h_theta, c = ev["h_theta"], ev["c"]
    finite = np.isfinite(h_theta) & np.isfinite(c)
    in_c = (h_theta >= 0) & finite
    # A non-finite value at a point that may lie in C is treated as a violation: nothing is shown there.
    suspicious = ~finite & ~(np.isfinite(h_theta) & (h_theta < 0))
    violating = (in_c & (c < margin)) | suspicious
    n_in_c = int(in_c.sum())
    n_viol = int(violating.sum())
    figures: dict = {
        "points": int(len(points)),
        "layout": "grid" if axes is not None else "sobol",
        "resolution": [len(a) for a in axes] if axes is not None else None,
        "box": {"lo": lo.tolist(), "hi": hi.tolist()},
        "margin": float(margin),
        "points_in_C": n_in_c,
        "min_margin": float(c[in_c].min()) if n_in_c else None,
        "violations": n_viol,
        "violation_fraction": (n_viol / n_in_c) if n_in_c else 0.0,
        "non_finite": int(suspicious.sum()),
        "area_C": n_in_c * cell,
        "area_h": int((ev["h"] >= 0).sum()) * cell,
        "cell_volume": cell,
    }
    true_safe = system.in_true_safe_set(points)
    figures["area_S"] = int(true_safe.sum()) * cell
    if system.kernel is not None:
        kernel = np.asarray(system.kernel(points), dtype=bool)
        k_count = int(kernel.sum())
        figures["kernel_area_grid"] = k_count * cell
        figures["kernel_area"] = float(system.kernel_area) if system.kernel_area is not None else k_count * cell
        figures["coverage"] = (int((in_c & kernel).sum()) / k_count) if k_count else None
        figures["leak"] = int((in_c & ~kernel).sum()) * cell
    clusters = []
    if axes is not None and n_viol:
        shape = tuple(len(a) for a in axes)
        labels, count = ndimage.label(violating.reshape(shape), structure=np.ones((3,) * len(shape)))
        flat = labels.ravel()
        idx = np.flatnonzero(flat)
        lab = flat[idx]
        cv = np.where(np.isfinite(c[idx]), c[idx], -np.inf)
        for k in range(1, count + 1):
            members = idx[lab == k]
            worst = members[np.argmin(cv[lab == k])]
            pts = points[members]
            clusters.append(
                {
                    "size": int(len(members)),
                    "volume": len(members) * cell,
                    "worst_x": points[worst].tolist(),
                    "worst_c": float(c[worst]),
                    "bbox_lo": pts.min(axis=0).tolist(),
                    "bbox_hi": pts.max(axis=0).tolist(),
                }
            )
        clusters.sort(key=lambda d: d["worst_c"] if np.isfinite(d["worst_c"]) else -np.inf)
    figures["clusters_total"] = len(clusters)
    figures["clusters"] = clusters[:50]
    # Seeds for IPOPT: the lowest c in C, spread out so the starts do not all land in one valley.
    spacing = (hi - lo) / 50.0
    cand = np.flatnonzero(in_c)
    worst_pts = spread_worst(points[cand], c[cand], seeds_out, spacing)
    figures["worst_points"] = [{"x": p.tolist()} for p in worst_pts[:10]]
    # Re-check the worst point of every cluster and the worst violating points overall.
    viol_idx = np.flatnonzero(violating)
    check = [np.array(cl["worst_x"]) for cl in clusters[:200]]
    if len(viol_idx):
        order = viol_idx[np.argsort(np.where(np.isfinite(c[viol_idx]), c[viol_idx], -np.inf))[:20]]
        check += list(points[order])
    counterexamples = recheck(barrier, np.array(check), margin, "grid") if check else []
    figures["rechecked"] = len(counterexamples)
    if counterexamples:
        status = "failed"
        where = f" ({len(clusters)} clusters)" if axes is not None else ""
        summary = f"{n_viol} of {n_in_c} points of C violate c >= {margin:g}{where}; worst re-checked c = {min(ce.c for ce in counterexamples):.4g}"
    elif n_viol:
        status = "inconclusive"
        summary = f"{n_viol} grid points flagged but none confirmed by the re-check"
    elif n_in_c == 0:
        status = "inconclusive"
        summary = "no grid point lies in C (h_theta >= 0): the set is empty or thinner than the grid"
    else:
        status = "passed"
        summary = f"no violation on {len(points)} points ({n_in_c} in C); min c = {figures['min_margin']:.4g}"
    artifacts: dict = {"seed_points": worst_pts}
    if axes is not None and len(axes) == 2:
        shape = (len(axes[0]), len(axes[1]))
        artifacts.update({"indexing": "ij", "axes": axes, "h_theta": h_theta.reshape(shape), "c": c.reshape(shape), "h": ev["h"].reshape(shape)})
    return CheckResult("grid", status, summary, time.perf_counter() - t0, figures, counterexamples, artifacts)
