"""Sampling for training: uniform samples of S and of C by rejection, and points on the boundary of C.

A pool of uniform samples of S with f, g, h and grad h precomputed (they do not
depend on theta) is drawn once; every step takes a fresh random subset, so the
samples of C follow C as it changes.  Boundary sampling (Liu et al., CoRL 2022)
bisects segments between points inside and outside C onto {h_theta = 0}.
"""

from __future__ import annotations

import numpy as np
import torch

from pcbf_verify.barrier import NeuralBarrier
from pcbf_verify.errors import InputError
from pcbf_verify.systems.base import ControlAffineSystem
from pcbf_verify.systems.periodic import wrap_periodic


def sample_safe_set(system: ControlAffineSystem, count: int, rng: np.random.Generator, tries: int = 1000) -> np.ndarray:
    """Up to ``count`` uniform samples of S = {h >= 0}: rejection from the box around S, at most ``tries`` draws."""
    lo, hi = system.safe_set_bounds()
    chunks, have = [], 0
    for _ in range(tries):
        x = lo + (hi - lo) * rng.random((max(count, 1024), system.n))
        x = x[system.h_values(x) >= 0]
        chunks.append(x)
        have += len(x)
        if have >= count:
            break
    return np.concatenate(chunks)[:count]


class SafeSetPool:
    """Uniform samples of S = {h >= 0} (rejection from a box around S) with their system values."""

    def __init__(self, system: ControlAffineSystem, size: int, rng: np.random.Generator):
        x = sample_safe_set(system, size, rng)
        if len(x) == 0:
            lo, hi = system.safe_set_bounds()
            raise InputError(f"system '{system.reference}': no sample of S = {{h >= 0}} found in the trainer's budget of "
                             f"uniform draws from the box {np.round(lo, 6).tolist()}..{np.round(hi, 6).tolist()}: "
                             "{h >= 0} is empty, or a tiny part of that box (give the system a safe_box around S)")
        self.system = system
        self.x = x
        lo, hi = system.safe_set_bounds()
        self.box_volume = float(np.prod(hi - lo))
        self.values = {k: torch.as_tensor(v) for k, v in system.evaluate(self.x).items()}
        self.xt = torch.as_tensor(self.x)

    def __len__(self) -> int:
        return len(self.x)

    def take(self, index: torch.Tensor) -> tuple[torch.Tensor, dict]:
        return self.xt[index], {k: v[index] for k, v in self.values.items()}

    def subset(self, count: int, generator: torch.Generator) -> tuple[torch.Tensor, dict]:
        index = torch.randint(len(self), (count,), generator=generator)
        return self.take(index)


def inside_mask(barrier: NeuralBarrier, x: torch.Tensor, h: torch.Tensor, level: float = 0.0) -> torch.Tensor:
    """Which samples lie in {h_theta >= level} (no gradient)."""
    with torch.no_grad():
        return h - barrier.delta(x) >= level


def boundary_points(
    barrier: NeuralBarrier,
    pool: SafeSetPool,
    count: int,
    generator: torch.Generator,
    steps: int = 20,
) -> tuple[torch.Tensor, dict]:
    """Points on {h_theta = 0} by bisection between samples of S inside and outside C.

    Points of the pool outside C are paired with points inside; without any outside
    point, C = S and its boundary is where h = 0, so segments run to the edge of S's box.
    """
    system = barrier.system
    x, vals = pool.subset(4 * count, generator)
    inside = inside_mask(barrier, x, vals["h"])
    x_in, x_out = x[inside], x[~inside]
    if len(x_in) == 0:
        return x[:0], {k: v[:0] for k, v in vals.items()}
    if len(x_out) == 0:
        lo, hi = (torch.as_tensor(b) for b in system.safe_set_bounds())
        x_out = lo + (hi - lo) * torch.rand((count, system.n), generator=generator, dtype=torch.float64)
        x_out = x_out + 0.05 * (hi - lo) * torch.sign(x_out - (lo + hi) / 2)
    a = x_in[torch.randint(len(x_in), (count,), generator=generator)]
    b = x_out[torch.randint(len(x_out), (count,), generator=generator)]
    with torch.no_grad():
        for _ in range(steps):
            mid = (a + b) / 2
            h_mid = torch.as_tensor(system.h_values(mid.numpy())) - barrier.delta(mid)
            keep_in = h_mid >= 0
            a = torch.where(keep_in[:, None], mid, a)
            b = torch.where(keep_in[:, None], b, mid)
    points = a
    values = {k: torch.as_tensor(v) for k, v in system.evaluate(points.numpy()).items()}
    return points, values


def neighbourhood(points: np.ndarray, system: ControlAffineSystem, count: int, radius: float, rng) -> np.ndarray:
    """The points and a Gaussian cloud of neighbours around each: periodic states wrapped into X's range, the
    others clipped to X (a clipped heading would pile a cloud at -pi or pi up on X's edge instead of going round)."""
    points = np.atleast_2d(points)
    if len(points) == 0:
        return points.reshape(0, system.n)
    scale = radius * (system.hi - system.lo)
    cloud = points[:, None, :] + rng.normal(size=(len(points), count, system.n)) * scale
    out = wrap_periodic(np.concatenate([points, cloud.reshape(-1, system.n)]), system.periodic, system.lo, system.hi)
    return np.clip(out, system.lo, system.hi)
