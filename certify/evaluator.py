"""Dense float64 evaluation of h_theta, its gradient and c(x) on batches of points (``FastEvaluator``).

The network's value and gradient are computed in matrix form (a forward pass and
one reverse sweep of matrix products in the (width, N) layout, with torch's
float64 kernels and no autograd) and the system's f, g, h, grad h through the
CasADi graph walker.  ``evaluate_on_c`` compacts each chunk before the expensive
parts: a point with h(x) < 0 is outside C without the network (h_theta =
h - MLP^2 <= h), and a point whose network value gives h_theta < 0 (or above the
band's upper level) needs no Jacobian, f or g.  The grid check (certify/grid.py),
the statistical check and the NLP's start values all evaluate through it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from functools import cached_property

import casadi as ca
import numpy as np
import torch

from pcbf_verify.barrier import Barrier
from pcbf_verify.graph import NumpyBackend, Program
from pcbf_verify.ops import get_activation
from pcbf_verify.ops.network import output_activation
from pcbf_verify.systems.base import casadi_name

EVALUATOR_CHUNK = 8192  # points per chunk: 8192-16384 measured fastest (a layer's (32, N) still in cache)


@contextmanager
def _one_torch_thread() -> Iterator[None]:
    """Run torch single-threaded inside the block, restoring the caller's setting after.

    The chunks run side by side in Python threads (torch and numpy release the GIL);
    torch's own OpenMP threads on top of them oversubscribe the cores, which on a
    loaded 2-core machine made each small matmul many times slower.
    """
    previous = torch.get_num_threads()
    if previous != 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if previous != 1:
            torch.set_num_threads(previous)


def _take_columns(a: torch.Tensor, columns: np.ndarray) -> torch.Tensor:
    """Columns of a (rows, N) tensor; numpy's take is about 3x faster here than index_select."""
    return torch.from_numpy(np.take(a.numpy(), columns, axis=1))


class _ScalarConstants(NumpyBackend):
    """NumpyBackend whose constants stay scalars: the same float64 results without filling arrays."""

    def const(self, value: float, batch: int) -> np.float64:
        return np.float64(value)


def _run_program(program: Program, x: np.ndarray) -> list[np.ndarray]:
    """Each output of a one-input program at points x (N, n), as (N, nnz) in column-major order."""
    inputs = [[x[:, j] for j in range(x.shape[1])]]
    result = []
    for values in program.run(_ScalarConstants(), inputs, len(x)):
        out = np.empty((len(x), len(values)))
        for j, v in enumerate(values):
            out[:, j] = v  # a scalar (constant output) broadcasts
        result.append(out)
    return result


class FastEvaluator:
    """Batched float64 evaluation of h_theta, grad h_theta and c_v for a fixed barrier."""

    def __init__(self, barrier: Barrier, chunk: int = EVALUATOR_CHUNK, threads: int | None = None):
        self.barrier = barrier
        self.system = barrier.system
        self.gamma = float(barrier.alpha.gamma)
        self.vertices = np.asarray(self.system.inputs.vertices, dtype=float)
        # 8192-16384 points per chunk measured fastest: fewer Python steps, a layer's (32, N) still in cache.
        self.chunk = max(1, int(chunk))
        # numpy and torch release the GIL in their kernels, so chunks run side by side in threads.
        self.threads = threads or min(2, os.cpu_count() or 1)
        # h - MLP^2 runs in matrix form; any other barrier through its own value_and_grad.
        form = barrier.network_form()
        self.neural = form is not None
        if self.neural:
            self.layers = [(torch.from_numpy(W), torch.from_numpy(b)[:, None]) for W, b in form.weights]
            self.activation = form.activation
            self.act = get_activation(self.activation)
            self.output_act = output_activation(form.output)  # after the plain last layer (None: none)
            self.center, self.scale, self.periodic = form.center, form.scale, tuple(form.periodic)
            if self.activation == "tanh":
                self._fold_tanh()

    def _fold_tanh(self) -> None:
        """Weights for tanh written as 2 r - 1 with r = 1 / (1 + e^(-2a)), the affine parts folded into the layers.

        The network then runs on r: e = exp(A r_prev + B), r = 1 / (1 + e), 3 elementwise ops per layer instead
        of 6, and tanh' = 1 - z^2 = 4 r (1 - r) with the 4 folded into the transposed weights of the sweep.
        Scalings by 2 and 4 are exact; only the shifted biases b - W 1 are rounded (about 1e-16).
        """
        hidden = self.layers[:-1]
        self.fold_forward = []
        for k, (W, b) in enumerate(hidden):
            if k == 0:
                self.fold_forward.append((-2.0 * W, -2.0 * b))
            else:
                self.fold_forward.append((-4.0 * W, -2.0 * (b - W.sum(dim=1, keepdim=True))))
        w, b = self.layers[-1]
        if hidden:
            self.fold_out = (2.0 * w, b - w.sum(dim=1, keepdim=True))
            # Sweep: (4 w)^T first, then (4 W_l)^T for the deeper layers and W_1^T for the first.
            self.fold_seed = (4.0 * w).T.contiguous()
        else:  # no hidden layer: the output layer reads the features themselves
            self.fold_out = (w, b)
            self.fold_seed = w.T.contiguous()
        self.fold_back = [W.T.contiguous() if k == 0 else (4.0 * W).T.contiguous() for k, (W, _) in enumerate(hidden)]

    @cached_property
    def h_program(self) -> Program:
        """The system's h alone: the same SX nodes as in system.function, so bitwise the same values."""
        system = self.system
        return Program(ca.Function(casadi_name(system.name, "h"), [system.x], [ca.densify(system.h)]))

    def _system_values(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """system.evaluate(x) with scalar constants: f (N, n), g (N, n, m), h (N,), grad_h (N, n), the same values."""
        program = self.system.program
        values = []
        for (rows, cols), out in zip(program.out_shapes, _run_program(program, x)):
            values.append(out.reshape(len(x), cols, rows).transpose(0, 2, 1))
        f, g, h, gh = values
        return {"f": f[:, :, 0], "g": g, "h": h[:, 0, 0], "grad_h": gh[:, :, 0]}

    def _features(self, x: np.ndarray) -> torch.Tensor:
        """Network inputs in the (features, N) layout: BLAS is far faster on W @ Z than on Z @ W.T here."""
        xt = x.T
        rows = []
        for i, p in enumerate(self.periodic):
            if p:
                rows += [np.sin(xt[i]), np.cos(xt[i])]
            else:
                rows.append((xt[i] - self.center[i]) / self.scale[i])
        return torch.from_numpy(np.stack(rows, axis=0))

    def _forward(self, x: np.ndarray) -> tuple[np.ndarray, list[tuple[torch.Tensor | None, torch.Tensor]]]:
        """MLP output (N,) and, per hidden layer, what the sweep needs: (pre-activation, value), for tanh (None, r);
        with a softplus output layer one more entry, (pre-activation, value) of the output (1, N).

        e = exp(-2a) overflows to inf for a < -354, which gives r = 0, tanh = -1 exactly: the overflow is harmless.
        """
        z = self._features(x)
        saved = []
        if self.activation == "tanh":
            for A, B in self.fold_forward:
                z = torch.addmm(B, A, z)
                z.exp_()
                z.add_(1.0)
                torch.reciprocal(z, out=z)
                saved.append((None, z))
            w2, c = self.fold_out
            return self._output(torch.addmm(c, w2, z), saved)
        for W, b in self.layers[:-1]:
            a = torch.addmm(b, W, z)
            z = self.act.torch(a)
            saved.append((a, z))
        W_last, b_last = self.layers[-1]
        return self._output(torch.addmm(b_last, W_last, z), saved)

    def _output(self, pre: torch.Tensor, saved: list) -> tuple[np.ndarray, list]:
        """The output (N,) from the last layer's (1, N); a softplus output layer saves its own entry for the sweep."""
        if self.output_act is None:
            return pre[0].numpy(), saved
        value = self.output_act.torch(pre)
        saved.append((pre, value))
        return value[0].numpy(), saved

    def _backward(self, x: np.ndarray, saved: list[tuple[torch.Tensor | None, torch.Tensor]]) -> np.ndarray:
        """Gradient of the MLP output in x (N, n) from the forward pass's saved layers (a reverse sweep)."""
        scale_out = None
        if self.output_act is not None:  # d softplus(y) / dy at the output, (1, N)
            pre, value = saved[-1]
            saved = saved[:-1]
            scale_out = self.output_act.torch_derivative(pre, value)
        if self.activation == "tanh":
            delta = self.fold_seed
            for Wt, (_, r) in zip(reversed(self.fold_back), reversed(saved)):
                d = torch.addcmul(r, r, r, value=-1.0)  # r (1 - r) = tanh' / 4
                d.mul_(delta)
                delta = torch.mm(Wt, d)
        else:
            delta = self.layers[-1][0].T  # d out / d (last hidden activation), broadcast over the points
            for (W, _), (pre, value) in zip(reversed(self.layers[:-1]), reversed(saved)):
                d = self.act.torch_derivative(pre, value)
                d.mul_(delta)
                delta = torch.mm(W.T, d)
        delta = delta.expand(-1, len(x))
        delta = (delta if scale_out is None else delta * scale_out).numpy()
        xt = x.T
        grad = np.empty_like(x)
        k = 0
        for i, p in enumerate(self.periodic):
            if p:
                grad[:, i] = delta[k] * np.cos(xt[i]) - delta[k + 1] * np.sin(xt[i])
                k += 2
            else:
                grad[:, i] = delta[k] / self.scale[i]
                k += 1
        return grad

    def _network(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """MLP output (N,) and its gradient in x (N, n)."""
        out, saved = self._forward(x)
        return out, self._backward(x, saved)

    def _condition(self, x: np.ndarray, h_theta: np.ndarray, grad: np.ndarray, ev: dict) -> np.ndarray:
        """c_v (N, k) from h_theta, its gradient and the system's f, g."""
        lf = np.einsum("ni,ni->n", grad, ev["f"])
        lg = np.einsum("ni,nim->nm", grad, ev["g"])
        return lf[:, None] + lg @ self.vertices.T + self.gamma * h_theta[:, None]

    def _chunk(self, x: np.ndarray) -> dict[str, np.ndarray]:
        ev = self._system_values(x)
        if self.neural:
            net, gnet = self._network(x)
            h_theta = ev["h"] - net * net
            grad = ev["grad_h"] - 2.0 * net[:, None] * gnet
        else:
            h_theta, grad = self.barrier.value_and_grad(x)
        cv = self._condition(x, h_theta, grad, ev)
        return {"h_theta": h_theta, "h": ev["h"], "grad": grad, "c_v": cv}

    def _map(self, fn, x: np.ndarray) -> list[dict[str, np.ndarray]]:
        """fn on each chunk of x, in threads when there are several chunks."""
        starts = range(0, len(x), self.chunk)

        def run(s: int) -> dict[str, np.ndarray]:
            with np.errstate(all="ignore"):
                return fn(x[s : s + self.chunk])

        with _one_torch_thread():
            if len(starts) > 1 and self.threads > 1:
                # OpenMP keeps the thread count per thread: each worker must set its own.
                with ThreadPoolExecutor(self.threads, initializer=torch.set_num_threads, initargs=(1,)) as pool:
                    return list(pool.map(run, starts))
            return [run(s) for s in starts]

    def evaluate(self, x: np.ndarray, keep: tuple[str, ...] = ("h_theta", "h", "grad", "c_v")) -> dict[str, np.ndarray]:
        """h_theta (N,), h (N,), grad (N, n), c_v (N, k) and c (N,) at points x (N, n); only ``keep`` plus c."""
        x = np.asarray(x, dtype=float).reshape(-1, self.system.n)
        _ = self.system.program  # built once, before the threads

        def run(xs: np.ndarray) -> dict[str, np.ndarray]:
            part = self._chunk(xs)
            part["c"] = part["c_v"].max(axis=1) if part["c_v"].shape[1] else np.full(len(xs), np.inf)
            return {k: v for k, v in part.items() if k in keep or k == "c"}

        parts = self._map(run, x)
        if not parts:
            return {k: np.zeros((0,)) for k in (*keep, "c")}
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def _compacted_chunk(self, x: np.ndarray, upper: float = np.inf) -> dict[str, np.ndarray]:
        """h, h_theta (NaN where h < 0) and c (NaN where h_theta < 0 or > upper) on one chunk, each step on fewer points."""
        N = len(x)
        h = _run_program(self.h_program, x)[0][:, 0]
        h_theta = np.full(N, np.nan)
        c = np.full(N, np.nan)
        # h_theta = h - MLP^2 <= h, also in float64 (rounding is monotone): h < 0 is outside C.
        # NaN h is kept, so it reaches the check as a non-finite value.
        idx1 = np.flatnonzero(~(h < 0))
        if len(idx1) == 0:
            return {"h": h, "h_theta": h_theta, "c": c, "outside_h": h < 0, "network": 0, "condition": 0}
        x1 = x[idx1]
        out, saved = self._forward(x1)
        ht1 = h[idx1] - out * out
        h_theta[idx1] = ht1
        sel = np.flatnonzero(~(ht1 < 0) & ~(ht1 > upper))  # NaN h_theta stays: it reaches the check as non-finite
        if len(sel):
            x2 = x1[sel]
            if len(sel) < len(idx1):
                saved = [(None if pre is None else _take_columns(pre, sel), _take_columns(z, sel)) for pre, z in saved]
            gnet = self._backward(x2, saved)
            ev = self._system_values(x2)
            o2 = out[sel]
            grad = ev["grad_h"] - 2.0 * o2[:, None] * gnet
            # h_theta again from the full system program, exactly as _chunk and barrier.evaluate compute it.
            ht2 = ev["h"] - o2 * o2
            h_theta[idx1[sel]] = ht2
            cv = self._condition(x2, ht2, grad, ev)
            c[idx1[sel]] = cv.max(axis=1) if cv.shape[1] else np.inf
        return {"h": h, "h_theta": h_theta, "c": c, "outside_h": h < 0, "network": len(idx1), "condition": len(sel)}

    def evaluate_on_c(self, x: np.ndarray, upper: float = np.inf) -> dict[str, np.ndarray | int]:
        """h, h_theta, c and outside_h (all (N,)) at x (N, n), and the counts ``network`` and ``condition``.

        Values are exact float64 where given.  For a neural barrier h_theta is NaN where h < 0
        (``outside_h``: outside C without the network) and c is NaN where h_theta < 0 or, for a
        band 0 <= h_theta <= ``upper`` (the statistical check's layer near the boundary of C),
        where h_theta > upper; ``network`` and ``condition`` count the points that needed the
        network and the full condition.  Without the compaction (a barrier not below h) c is
        computed everywhere and the caller selects the band.
        """
        x = np.asarray(x, dtype=float).reshape(-1, self.system.n)
        if not (self.neural and self.barrier.below_h):
            # Only h_theta <= h lets h < 0 decide "outside C": otherwise nothing can be skipped.
            ev = self.evaluate(x, keep=("h_theta", "h"))
            n = len(x)
            return {"h": ev["h"], "h_theta": ev["h_theta"], "c": ev["c"], "outside_h": np.zeros(n, dtype=bool),
                    "network": n, "condition": n}
        # Build the CasADi programs here, once: CasADi is not known to be thread-safe.
        _ = self.h_program, self.system.program
        parts = self._map(lambda xs: self._compacted_chunk(xs, float(upper)), x)
        if not parts:
            return {"h": np.zeros(0), "h_theta": np.zeros(0), "c": np.zeros(0), "outside_h": np.zeros(0, dtype=bool),
                    "network": 0, "condition": 0}
        result: dict = {k: np.concatenate([p[k] for p in parts]) for k in ("h", "h_theta", "c", "outside_h")}
        result.update({k: int(sum(p[k] for p in parts)) for k in ("network", "condition")})
        return result
