"""The lecture's pendulum: theta'' = (g/l) sin(theta) + u/(m l^2), |u| <= 3, |theta| <= 0.3.

The lecture leaves m, l, g and the rate bound out.  Chosen here and kept fixed:
m = 1 kg, l = 1 m, g = 9.81 m/s^2 (so the pendulum can just be held at
|theta| = 0.3: 9.81 sin 0.3 = 2.90 < 3), and |theta'| <= 1.5 rad/s so that S is
bounded and lies inside X = [-0.5, 0.5] x [-2.5, 2.5].
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope, box_constraints, soft_min
from pcbf_verify.systems.pendulum_kernel import pendulum_kernel, pendulum_kernel_area


def pendulum_lqr(
    mass: float = 1.0,
    length: float = 1.0,
    gravity: float = 9.81,
    u_max: float = 3.0,
    theta_max: float = 0.3,
    rate_max: float = 1.5,
    sharpness: float = 20.0,
) -> ControlAffineSystem:
    x = ca.SX.sym("x", 2)
    theta, w = x[0], x[1]
    a, b = gravity / length, 1.0 / (mass * length**2)
    h = soft_min(box_constraints(x, [-theta_max, -rate_max], [theta_max, rate_max], [0, 1]), sharpness)

    def true_safe(z):
        return (np.abs(z[:, 0]) <= theta_max) & (np.abs(z[:, 1]) <= rate_max)

    kernel = None
    area = None
    if a * np.sin(theta_max) < b * u_max:

        def kernel(z):
            return pendulum_kernel(z, a=a, b_umax=b * u_max, theta_max=theta_max, w_max=rate_max)

        area = pendulum_kernel_area(a=a, b_umax=b * u_max, theta_max=theta_max, w_max=rate_max)
    return ControlAffineSystem(
        name="pendulum_lqr",
        x=x,
        f=ca.vertcat(w, a * ca.sin(theta)),
        g=ca.vertcat(0, b),
        h=h,
        state_lo=(-theta_max - 0.2, -rate_max - 1.0),
        state_hi=(theta_max + 0.2, rate_max + 1.0),
        inputs=InputPolytope.box([-u_max], [u_max]),
        state_names=("theta", "theta_dot"),
        input_names=("u",),
        params={
            "mass": float(mass),
            "length": float(length),
            "gravity": float(gravity),
            "u_max": float(u_max),
            "theta_max": float(theta_max),
            "rate_max": float(rate_max),
            "sharpness": float(sharpness),
        },
        safe_set=f"|theta| <= {theta_max}, |theta_dot| <= {rate_max}",
        true_safe=true_safe,
        kernel=kernel,
        kernel_area=area,
        kernel_description="braking arcs with u = -+u_max: w^2/2 <= F(theta_max) - F(+-theta), F(t) = b u_max t + a cos t",
        safe_box=((-theta_max, -rate_max), (theta_max, rate_max)),
        notes="m = 1 kg, l = 1 m, g = 9.81 m/s^2, |theta_dot| <= 1.5 rad/s chosen where the lecture is silent",
    )
