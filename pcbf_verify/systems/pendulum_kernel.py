"""Analytic viability kernel of a torque-limited pendulum in a box (shared by both pendulums).

For w' = a sin(theta) + b u, |u| <= u_max, |theta| <= theta_max, |w| <= w_max and
a sin(theta_max) < b u_max, braking with u = -u_max (w >= 0) is optimal.  Energy
along the braking arc gives the kernel:

    w^2/2 <= F(theta_max) - F(theta)   for w >= 0,  F(t) = b u_max t + a cos t,

mirrored for w <= 0.  F is increasing on the box because a sin t < b u_max there.
"""

from __future__ import annotations

import numpy as np


def pendulum_kernel(x: np.ndarray, a: float, b_umax: float, theta_max: float, w_max: float) -> np.ndarray:
    theta, w = x[:, 0], x[:, 1]
    F = lambda t: b_umax * t + a * np.cos(t)  # noqa: E731
    in_box = (np.abs(theta) <= theta_max) & (np.abs(w) <= w_max)
    up = w**2 / 2 <= F(theta_max) - F(theta)
    down = w**2 / 2 <= F(theta_max) - F(-theta)
    return in_box & np.where(w >= 0, up, down)


def pendulum_kernel_area(a: float, b_umax: float, theta_max: float, w_max: float, points: int = 200001) -> float:
    """Area of the kernel: integral over theta of the admissible rate band (trapezoid rule)."""
    theta = np.linspace(-theta_max, theta_max, points)
    F = lambda t: b_umax * t + a * np.cos(t)  # noqa: E731
    up = np.minimum(w_max, np.sqrt(np.maximum(0.0, 2 * (F(theta_max) - F(theta)))))
    down = np.minimum(w_max, np.sqrt(np.maximum(0.0, 2 * (F(theta_max) - F(-theta)))))
    return float(np.trapezoid(up + down, theta))
