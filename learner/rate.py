"""``--gamma rate``: alpha's rate from how fast the system moves h, instead of the fixed default 1/s.

alpha(s) = gamma s sets how fast h_theta may fall inside C.  The largest feasible C grows with
gamma (a barrier valid for gamma_1 is valid for every gamma_2 > gamma_1, because h_theta >= 0 on C),
but a gamma far above the system's own rate leaves the condition binding only in a thin layer
along the boundary of C, which sampled training does not resolve; a gamma far below it makes the
condition bind deep inside C and shrinks it.  Measured (docs/training.md, "The rate of alpha"),
training alone: the planar quadrotor's C holds 84 % of S at gamma = 5 (its rate), 69 % at 1, with the same
violating share; the quadrotor's C and violations barely change; the double integrator, whose rate is 0.22,
trains violations it cannot remove at gamma = 2-3.
It is an option, not the default: on pendulum_lqr (rate 2.44 -> gamma 2) the loop certified none of seeds 0-2
(seed 0: 90.6 % of the kernel at gamma = 1, 4.5 % at 2), and on the quadrotor the loop's fine-tunes shrank C
without removing its violations.
"""

from __future__ import annotations

import math

import numpy as np

from learner.sampling import sample_safe_set
from pcbf_verify.systems.base import ControlAffineSystem

RATE_SAMPLES = 20_000
RATE_FLOOR = 1.0  # the rate never goes below the former fixed default, so the slow systems it trained keep it


def safe_samples(system: ControlAffineSystem, count: int, seed: int = 0) -> np.ndarray:
    """Up to ``count`` uniform samples of S, seeded: the rate is a property of the system, not of a training run."""
    return sample_safe_set(system, count, np.random.default_rng(seed), tries=200)


def h_rate(system: ControlAffineSystem, samples: int = RATE_SAMPLES, seed: int = 0) -> float | None:
    """r = median over samples of S of max_v |grad h . (f + g v)|, divided by the largest sampled h (1/time).

    Uniform samples of S (seeded, so the value is a property of the system); None when no sample lies in S.
    """
    x = safe_samples(system, samples, seed)
    if not len(x):
        return None
    ev = system.evaluate(x)
    fields = ev["f"][:, None, :] + np.einsum("nij,kj->nki", ev["g"], system.inputs.vertices)
    speed = np.abs(np.einsum("ni,nki->nk", ev["grad_h"], fields)).max(axis=1)
    speed, h = speed[np.isfinite(speed)], ev["h"][np.isfinite(ev["h"])]
    if not len(speed) or not len(h) or np.max(h) <= 0:
        return None
    return float(np.median(speed)) / float(np.max(h))


def one_figure(value: float) -> float:
    """``value`` rounded to one significant figure (2.46 -> 2, 7.94 -> 8, 25 -> 30, 0.43 -> 0.4)."""
    if not (value > 0 and math.isfinite(value)):
        raise ValueError("one_figure needs a finite positive value")
    scale = 10.0 ** math.floor(math.log10(value))
    return math.floor(value / scale + 0.5) * scale  # half up: 2.5 -> 3


def default_gamma(system: ControlAffineSystem) -> float:
    """gamma = max(1, r) to one significant figure, r = ``h_rate(system)`` (1 when S has no sample).

    The catalog: double integrator r = 0.22 and inverted pendulum 1.02 -> 1 (unchanged), Dubins car 0.43 -> 1,
    pendulum_lqr 2.44 -> 2, planar quadrotor 5.17 -> 5, quadrotor 7.01 -> 7.
    """
    r = h_rate(system)
    if r is None or not math.isfinite(r):
        return RATE_FLOOR
    return one_figure(max(RATE_FLOOR, r))
