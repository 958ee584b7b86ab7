"""Double integrator p' = v, v' = u (PCBF slides, eqs. 38-42)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope, box_constraints, soft_min


def double_integrator(sharpness: float = 20.0) -> ControlAffineSystem:
    """X = [-6, 6]^2, U = [-1, 1], S = [-5, 5]^2 with h the soft-min of its normalized faces."""
    L, V, a = 5.0, 5.0, 1.0
    x = ca.SX.sym("x", 2)
    v = x[1]
    h = soft_min(box_constraints(x, [-L, -V], [L, V], [0, 1]), sharpness)

    def true_safe(z):
        return (np.abs(z[:, 0]) <= L) & (np.abs(z[:, 1]) <= V)

    def kernel(z):
        # Braking at full effort stops in v^2/(2a); the kernel is what can stop before the wall.
        pz, vz = z[:, 0], z[:, 1]
        return true_safe(z) & np.where(vz >= 0, pz <= L - vz**2 / (2 * a), pz >= -L + vz**2 / (2 * a))

    v_star = min(V, 2 * np.sqrt(a * L))
    return ControlAffineSystem(
        name="double_integrator",
        x=x,
        f=ca.vertcat(v, 0),
        g=ca.vertcat(0, 1),
        h=h,
        state_lo=(-6.0, -6.0),
        state_hi=(6.0, 6.0),
        inputs=InputPolytope.box([-a], [a]),
        state_names=("p", "v"),
        input_names=("u",),
        params={"sharpness": float(sharpness)},
        safe_set="-5 <= p <= 5, -5 <= v <= 5",
        true_safe=true_safe,
        kernel=kernel,
        kernel_area=float(2 * (2 * L * v_star - v_star**3 / (6 * a))),
        kernel_description="p <= 5 - v^2/2 (v >= 0), p >= -5 + v^2/2 (v <= 0), inside S",
        safe_box=((-L, -V), (L, V)),
    )
