"""A violation search inside training: points of C that a random local search drives toward low c.

Uniform samples meet the violating part of C in proportion to its volume (0.2-1 % of C in 3-D and 6-D, so 4-20
of 2048 samples a step), and the learn-verify loop's counterexamples are fixed points that the network moves away
from.  The search keeps ``size`` points that follow the violations as the network changes: each step every point
proposes ``trials`` Gaussian moves (``scale`` times X's width per state, periodic states wrapped), and keeps the
one with the lowest c among those in C (c only binds on C); the ``refresh`` share of the points whose c is
highest is redrawn from the pool (uniform in S), so the search keeps exploring.  Zeroth order and exact: c is
evaluated from the system's own values, no gradient of f, g or h is needed.

The points enter the feasibility loss as a term of their own beside the samples' and the hard set's
(``Trainer.losses``); they are training data only, never evidence: every check and certificate samples afresh.
"""

from __future__ import annotations

import numpy as np
import torch

from pcbf_verify.barrier import NeuralBarrier
from pcbf_verify.systems.base import ControlAffineSystem
from pcbf_verify.systems.periodic import wrap_periodic


def _wrap(points: np.ndarray, system: ControlAffineSystem) -> np.ndarray:
    """Clip to X along ordinary states, wrap into [lo, lo + 2 pi) along periodic ones."""
    periodic = np.asarray(system.periodic, dtype=bool)
    wrapped = wrap_periodic(points, periodic, system.lo, system.hi)
    return np.where(periodic, wrapped, np.clip(points, system.lo, system.hi))


class ViolationSearch:
    """The search's points (numpy) and their system values (torch), advanced once per training step."""

    def __init__(self, system: ControlAffineSystem, size: int, trials: int, scale: float, refresh: float,
                 rng: np.random.Generator):
        self.system = system
        self.size = int(size)
        self.trials = int(trials)
        self.scale = float(scale) * (system.hi - system.lo)
        self.refresh = float(refresh)
        self.rng = rng
        self.x: np.ndarray | None = None

    def _conditions(self, barrier: NeuralBarrier, x: np.ndarray) -> tuple[np.ndarray, dict]:
        """(score (N,), system values) at x: c where h_theta >= 0, +inf outside C."""
        values = {k: torch.as_tensor(v) for k, v in self.system.evaluate(x).items()}
        with torch.no_grad():
            c, h_theta = barrier.condition_torch(torch.as_tensor(x), values)
        score = np.where(h_theta.numpy() >= 0, c.numpy(), np.inf)
        return score, values

    def step(self, barrier: NeuralBarrier, pool_x: np.ndarray) -> tuple[torch.Tensor, dict]:
        """Advance the search by one move per point; return the points and their system values for the loss."""
        if self.x is None:
            self.x = pool_x[self.rng.integers(len(pool_x), size=self.size)]
        n = self.system.n
        moves = self.x[:, None, :] + self.rng.normal(size=(self.size, self.trials, n)) * self.scale
        candidates = np.concatenate([self.x[:, None, :], _wrap(moves.reshape(-1, n), self.system)
                                     .reshape(self.size, self.trials, n)], axis=1)  # (size, trials + 1, n)
        flat = candidates.reshape(-1, n)
        score, values = self._conditions(barrier, flat)
        score = score.reshape(self.size, self.trials + 1)
        best = np.argmin(score, axis=1)
        pick = np.arange(self.size) * (self.trials + 1) + best
        self.x = flat[pick]
        kept = score[np.arange(self.size), best]
        values = {k: v[torch.as_tensor(pick)] for k, v in values.items()}
        redraw = int(round(self.refresh * self.size))
        if redraw:
            # The highest scores (outside C first, then the best satisfied) make room for fresh pool samples.
            worst = np.argsort(-kept, kind="stable")[:redraw]
            fresh = pool_x[self.rng.integers(len(pool_x), size=redraw)]
            self.x[worst] = fresh
            fresh_values = self.system.evaluate(fresh)
            index = torch.as_tensor(worst)
            for k, v in fresh_values.items():  # values[k] is a copy already (indexed by pick above)
                values[k][index] = torch.as_tensor(v)
        return torch.as_tensor(self.x.copy()), values
