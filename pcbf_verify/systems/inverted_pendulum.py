"""Inverted pendulum theta' = w, w' = sin(theta) + u (PCBF slides, eqs. 43-47)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope, box_constraints, soft_min
from pcbf_verify.systems.pendulum_kernel import pendulum_kernel, pendulum_kernel_area


def inverted_pendulum(sharpness: float = 20.0) -> ControlAffineSystem:
    """X: theta in [-pi, pi], w in [-1, 1]; U = [-1, 1]; S: |theta| <= pi/3, |w| <= 1.

    S shares the faces w = +-1 with X; the soft-min is strictly negative there, so
    {h >= 0} stays off the edge of X as the certificate requires.  theta is not
    treated as periodic: S lies well inside (-pi, pi).
    """
    tmax, wmax = np.pi / 3, 1.0
    x = ca.SX.sym("x", 2)
    theta, w = x[0], x[1]
    h = soft_min(box_constraints(x, [-tmax, -wmax], [tmax, wmax], [0, 1]), sharpness)

    def true_safe(z):
        return (np.abs(z[:, 0]) <= tmax) & (np.abs(z[:, 1]) <= wmax)

    def kernel(z):
        return pendulum_kernel(z, a=1.0, b_umax=1.0, theta_max=tmax, w_max=wmax)

    return ControlAffineSystem(
        name="inverted_pendulum",
        x=x,
        f=ca.vertcat(w, ca.sin(theta)),
        g=ca.vertcat(0, 1),
        h=h,
        state_lo=(-np.pi, -1.0),
        state_hi=(np.pi, 1.0),
        inputs=InputPolytope.box([-1.0], [1.0]),
        state_names=("theta", "omega"),
        input_names=("u",),
        params={"sharpness": float(sharpness)},
        safe_set="-pi/3 <= theta <= pi/3, -1 <= omega <= 1",
        true_safe=true_safe,
        kernel=kernel,
        kernel_area=pendulum_kernel_area(a=1.0, b_umax=1.0, theta_max=tmax, w_max=wmax),
        kernel_description="omega^2/2 <= (pi/3 - theta) + 1/2 - cos(theta) for omega >= 0, mirrored, inside S",
        safe_box=((-tmax, -wmax), (tmax, wmax)),
    )
