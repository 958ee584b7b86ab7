"""12-state quadrotor (PCBF slides): position, velocity, ZYX Euler angles, body rates; 4 inputs.

The slides give the structure (v' = F/m - g, Euler rates from body rates,
w' = I^-1 tau) and the obstacle, not the constants.  Chosen here and kept fixed:
m = 1.0 kg, I = diag(0.0082, 0.0082, 0.0149) kg m^2 (a 1 kg, 0.25 m-arm frame),
thrust F in [0, 2 m g], torques |tau_x|, |tau_y| <= 0.5 N m, |tau_z| <= 0.2 N m
(a box: 16 vertices).  The gyroscopic term w x I w is kept, so f depends on w.

Safe set: outside the obstacle -1.25 <= x <= -0.5, |y| <= 0.125 inflated by 0.25
(x <= -1.5 or x >= -0.25 or |y| >= 0.375), within a flight box that lies inside X.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope, box_constraints, soft_max, soft_min

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "wx", "wy", "wz")
SAFE_LO = (-2.5, -1.0, 0.5, -2.0, -2.0, -2.0, -np.pi / 4, -np.pi / 4, -np.pi / 2, -2.0, -2.0, -2.0)
SAFE_HI = (1.0, 1.0, 2.5, 2.0, 2.0, 2.0, np.pi / 4, np.pi / 4, np.pi / 2, 2.0, 2.0, 2.0)
MARGIN = (0.5, 0.5, 0.5, 1.0, 1.0, 1.0, np.pi / 12, np.pi / 12, 0.5, 1.0, 1.0, 1.0)
INERTIA = (0.0082, 0.0082, 0.0149)  # kg m^2, diagonal
GRAVITY = 9.81  # m/s^2
OBSTACLE = ((-1.25, -0.5), (-0.125, 0.125))  # the slides' rectangle in x and y (S keeps out of it inflated by 0.25)
# The obstacle flight (pcbf_verify.filters.flight): hovering starts in a box of positions before the obstacle and a goal
# beyond it.  C must contain both (the system's ``required`` states): hovering, every other coordinate 0.
FLIGHT_START = ((-2.3, -0.1, 1.3), (-1.9, 0.1, 1.7))  # x, y, z
FLIGHT_GOAL = (0.5, 0.0, 1.5)
GOAL_RADIUS = 0.1  # m: a flight has reached the goal this close to it


def hovering_box(lo3, hi3) -> tuple:
    """The 12-state box of hovering states over the positions [lo3, hi3] (velocities, angles and rates 0)."""
    return (tuple(lo3) + (0.0,) * 9, tuple(hi3) + (0.0,) * 9)


def flight_region() -> tuple:
    """The start region and the cube of side 2 GOAL_RADIUS around the goal, hovering: the states C must contain."""
    goal_lo = tuple(g - GOAL_RADIUS for g in FLIGHT_GOAL)
    goal_hi = tuple(g + GOAL_RADIUS for g in FLIGHT_GOAL)
    return (hovering_box(*FLIGHT_START), hovering_box(goal_lo, goal_hi))


def quadrotor(mass: float = 1.0, sharpness: float = 20.0) -> ControlAffineSystem:
    grav = GRAVITY
    inertia = np.array(INERTIA)
    x = ca.SX.sym("x", 12)
    vel = x[3:6]
    phi, theta, psi = x[6], x[7], x[8]
    w = x[9:12]
    cphi, sphi, cth, sth, cpsi, spsi = ca.cos(phi), ca.sin(phi), ca.cos(theta), ca.sin(theta), ca.cos(psi), ca.sin(psi)
    thrust_dir = ca.vertcat(cpsi * sth * cphi + spsi * sphi, spsi * sth * cphi - cpsi * sphi, cth * cphi)
    euler_rates = ca.vertcat(
        w[0] + sphi * sth / cth * w[1] + cphi * sth / cth * w[2],
        cphi * w[1] - sphi * w[2],
        sphi / cth * w[1] + cphi / cth * w[2],
    )
    Iw = ca.vertcat(*[inertia[i] * w[i] for i in range(3)])
    gyro = ca.cross(w, Iw)
    f = ca.vertcat(vel, 0, 0, -grav, euler_rates, *[-gyro[i] / inertia[i] for i in range(3)])
    g = ca.SX.zeros(12, 4)
    for i in range(3):
        g[3 + i, 0] = thrust_dir[i] / mass
        g[9 + i, 1 + i] = 1.0 / inertia[i]
    s = 0.5  # length scale of the obstacle constraints
    outside_obstacle = soft_max([(-1.5 - x[0]) / s, (x[0] + 0.25) / s, (-0.375 - x[1]) / s, (x[1] - 0.375) / s], sharpness)
    h = soft_min([outside_obstacle, *box_constraints(x, SAFE_LO, SAFE_HI, range(12))], sharpness)
    lo = tuple(a - m for a, m in zip(SAFE_LO, MARGIN))
    hi = tuple(b + m for b, m in zip(SAFE_HI, MARGIN))

    def true_safe(z):
        in_box = np.all((z >= np.array(SAFE_LO)) & (z <= np.array(SAFE_HI)), axis=1)
        free = (z[:, 0] <= -1.5) | (z[:, 0] >= -0.25) | (np.abs(z[:, 1]) >= 0.375)
        return in_box & free

    return ControlAffineSystem(
        name="quadrotor",
        x=x,
        f=f,
        g=g,
        h=h,
        state_lo=lo,
        state_hi=hi,
        inputs=InputPolytope.box([0.0, -0.5, -0.5, -0.2], [2 * mass * grav, 0.5, 0.5, 0.2]),
        state_names=STATE_NAMES,
        input_names=("thrust", "tau_x", "tau_y", "tau_z"),
        params={"mass": float(mass), "sharpness": float(sharpness)},
        safe_set="outside the inflated obstacle (x <= -1.5 or x >= -0.25 or |y| >= 0.375) inside the flight box",
        true_safe=true_safe,
        safe_box=(SAFE_LO, SAFE_HI),
        required=flight_region(),
        notes="m = 1 kg, I = diag(0.0082, 0.0082, 0.0149), F in [0, 2mg], |tau| <= (0.5, 0.5, 0.2) chosen where the slides are silent",
    )
