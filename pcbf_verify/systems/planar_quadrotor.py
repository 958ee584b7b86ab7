"""Planar quadrotor (6 states y, z, phi, y', z', phi'; two rotor thrusts in a box) between a floor, a ceiling and walls.

Dynamics and constants from Yang, Dai, Tedrake et al., "Lyapunov-stable neural control for state and
output feedback" (ICML 2024), their ``quadrotor2d`` (after Stanford ASL's neural-network-lyapunov):

    y''   = -sin(phi) (u1 + u2) / m
    z''   =  cos(phi) (u1 + u2) / m - g
    phi'' =  l (u1 - u2) / I

with arm length l = 0.25 m, mass m = 0.486 kg, inertia I = 0.00383 kg m^2, g = 9.81 m/s^2.

Chosen here where the sources are silent, and kept fixed: each thrust in [0, m g] (thrust-to-weight 2, a
box: 4 vertices); S = a room |y| <= 1.5 m, 0 <= z <= 1.5 m (floor and ceiling), with the flight limits
|phi| <= pi/4, |y'|, |z'| <= 1.5 m/s, |phi'| <= 3 rad/s.  The input limits make S non-invariant: at the floor
falling at 1.5 m/s, full thrust decelerates at most at g, so the state leaves S.  X grows S's box by a margin
on each side so that h < 0 on the faces of X.  h is the soft-min of the twelve normalized box constraints
(never above the true minimum, so {h >= 0} lies inside S).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope, box_constraints, soft_min

STATE_NAMES = ("y", "z", "phi", "vy", "vz", "omega")
SAFE_LO = (-1.5, 0.0, -np.pi / 4, -1.5, -1.5, -3.0)
SAFE_HI = (1.5, 1.5, np.pi / 4, 1.5, 1.5, 3.0)
MARGIN = (0.25, 0.25, np.pi / 12, 0.5, 0.5, 1.0)


def planar_quadrotor(
    mass: float = 0.486, inertia: float = 0.00383, length: float = 0.25, sharpness: float = 20.0
) -> ControlAffineSystem:
    """The room S inside X = S's box grown by MARGIN; U = [0, m g]^2.

    The keywords are the model's physical parameters (recorded in ``params``, part of the fingerprint).
    """
    if not (mass > 0 and inertia > 0 and length > 0 and sharpness > 0):
        raise ValueError("planar_quadrotor needs positive mass, inertia, length and sharpness")
    grav = 9.81
    x = ca.SX.sym("x", 6)
    phi = x[2]
    f = ca.vertcat(x[3], x[4], x[5], 0, -grav, 0)
    g = ca.SX.zeros(6, 2)
    g[3, 0] = g[3, 1] = -ca.sin(phi) / mass
    g[4, 0] = g[4, 1] = ca.cos(phi) / mass
    g[5, 0] = length / inertia
    g[5, 1] = -length / inertia
    h = soft_min(box_constraints(x, SAFE_LO, SAFE_HI, range(6)), sharpness)
    lo = tuple(a - m for a, m in zip(SAFE_LO, MARGIN))
    hi = tuple(b + m for b, m in zip(SAFE_HI, MARGIN))

    def true_safe(z):
        z = np.atleast_2d(z)
        return np.all((z >= np.array(SAFE_LO)) & (z <= np.array(SAFE_HI)), axis=1)

    return ControlAffineSystem(
        name="planar_quadrotor",
        x=x,
        f=f,
        g=g,
        h=h,
        state_lo=lo,
        state_hi=hi,
        inputs=InputPolytope.box([0.0, 0.0], [mass * grav, mass * grav]),
        state_names=STATE_NAMES,
        input_names=("u1", "u2"),
        params={"mass": float(mass), "inertia": float(inertia), "length": float(length),
                "sharpness": float(sharpness)},
        safe_set="the room |y| <= 1.5, 0 <= z <= 1.5 with |phi| <= pi/4, |y'|, |z'| <= 1.5, |phi'| <= 3",
        true_safe=true_safe,
        safe_box=(SAFE_LO, SAFE_HI),
        notes="l = 0.25 m, m = 0.486 kg, I = 0.00383 kg m^2 (Yang et al., ICML 2024, quadrotor2d); "
              "thrusts in [0, m g] and the room chosen where the source is silent",
    )
