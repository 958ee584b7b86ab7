"""The quadrotor's obstacle flight (PCBF slides): a nominal controller flies straight through the obstacle to a goal
beyond it; the CBF-QP with all four inputs filters it, and the same controller runs unfiltered beside it.

Simulation evidence for the 12-state ``quadrotor`` of the catalog, not part of any claim.  The nominal
controller is a cascade (position PD with saturated acceleration -> thrust and roll/pitch set points ->
attitude PD on torques), the standard near-hover design; it knows nothing of the obstacle.  A collision is a
state inside the true obstacle rectangle of the slides (not the inflated one S keeps out); an exit from C is
what ``simulate`` counts (h_theta below minus its tolerance at a sample or between samples).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pcbf_verify.filters.base import FilterInputError, Unfiltered
from pcbf_verify.filters.cbf_qp import CBFQP
from pcbf_verify.filters.simulate import sample_in_set, simulate
from pcbf_verify.filters.study import run_row
from pcbf_verify.jsonsafe import json_safe
from pcbf_verify.systems.quadrotor import (
    FLIGHT_GOAL,
    FLIGHT_START,
    GOAL_RADIUS,
    GRAVITY,
    INERTIA,
    OBSTACLE,
    SAFE_HI,
    SAFE_LO,
    hovering_box,
)


@dataclass(frozen=True)
class Flight:
    """The flight's setting: where the starts are drawn, the goal, the horizon and the controller's gains."""

    start_lo: tuple = FLIGHT_START[0]  # x, y, z of the start region (velocities, angles and rates 0)
    start_hi: tuple = FLIGHT_START[1]
    goal: tuple = FLIGHT_GOAL  # beyond the obstacle: the straight line from any start crosses it
    t_final: float = 8.0
    dt: float = 0.02
    position_gain: float = 1.0  # rad/s: natural frequency of the position loop
    attitude_gain: float = 8.0  # rad/s: of the attitude loop
    damping: float = 0.8
    max_acceleration: float = 3.0  # m/s^2, horizontal
    max_tilt: float = 0.5  # rad
    tolerance: float = 1e-3  # starts have h_theta >= tolerance


def nominal_controller(system, flight: Flight):
    """u_des(t, x) (N, 4): fly to ``flight.goal`` by the cascade, blind to the obstacle; thrust and torques clipped to U."""
    mass = float(system.params.get("mass", 1.0))
    goal = np.asarray(flight.goal, dtype=float)
    wp, wa, zeta = flight.position_gain, flight.attitude_gain, flight.damping
    lo, hi = system.inputs.lo, system.inputs.hi

    def u_des(t: float, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)
        acc = wp**2 * (goal - x[:, 0:3]) - 2 * zeta * wp * x[:, 3:6]
        horizontal = np.linalg.norm(acc[:, :2], axis=1, keepdims=True)
        acc[:, :2] *= np.minimum(1.0, flight.max_acceleration / np.maximum(horizontal, 1e-12))
        acc[:, 2] += GRAVITY
        phi, theta = x[:, 6], x[:, 7]
        theta_des = np.clip(np.arctan2(acc[:, 0], acc[:, 2]), -flight.max_tilt, flight.max_tilt)
        phi_des = np.clip(np.arctan2(-acc[:, 1], np.hypot(acc[:, 0], acc[:, 2])), -flight.max_tilt, flight.max_tilt)
        thrust = mass * acc[:, 2] / np.maximum(np.cos(phi) * np.cos(theta), 0.5)
        angles_des = np.stack([phi_des, theta_des, np.zeros(len(x))], axis=1)
        torque = np.asarray(INERTIA) * (wa**2 * (angles_des - x[:, 6:9]) - 2 * zeta * wa * x[:, 9:12])
        return np.clip(np.column_stack([thrust, torque]), lo, hi)

    return u_des


def obstacle_distance(points: np.ndarray) -> np.ndarray:
    """Distance in the x-y plane from each state to the obstacle rectangle of the slides (0 inside it)."""
    (x0, x1), (y0, y1) = OBSTACLE
    dx = np.maximum(np.maximum(x0 - points[..., 0], points[..., 0] - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - points[..., 1], points[..., 1] - y1), 0.0)
    return np.hypot(dx, dy)


def flight_starts(barrier, count: int, flight: Flight, rng: np.random.Generator) -> np.ndarray:
    """``count`` hovering states (zero velocities, angles, rates) uniform in the start region and in C."""
    n = barrier.system.n
    if n != 12:
        raise FilterInputError(f"the obstacle flight is for the 12-state quadrotor; this system has {n} states")
    # Uniform in the position box, the other coordinates exactly 0 (a box of zero width there).
    lo, hi = (np.array(side, dtype=float) for side in hovering_box(flight.start_lo, flight.start_hi))
    return sample_in_set(barrier.system, barrier.h, count, rng, level=flight.tolerance, box=(lo, hi))


def applies(system) -> bool:
    """Whether the obstacle flight is defined for the system: the catalog's 12-state quadrotor."""
    return system.name == "quadrotor" and system.n == 12 and system.m == 4


def flight_study(barrier, count: int = 100, flight: Flight | None = None, seed: int = 0) -> tuple[dict, list]:
    """Return (the certificate's ``closed_loop`` entry with its ``flight`` figures, [filtered, unfiltered runs]).

    ``count`` hovering starts uniform in the start region and in C; both runs fly the same nominal controller.
    """
    flight = flight or Flight()
    system = barrier.system
    if not applies(system):
        raise FilterInputError(f"the obstacle flight is for the catalog's 12-state quadrotor, not '{system.name}'")
    rng = np.random.default_rng(seed)
    x0 = flight_starts(barrier, count, flight, rng)
    u_des = nominal_controller(system, flight)
    started = time.perf_counter()
    qp = CBFQP(barrier, dt=flight.dt, qp_backend="clarabel")
    runs = [simulate(system, qp, u_des, x0, flight.t_final, dt=flight.dt, name="cbf_qp/flight"),
            simulate(system, Unfiltered(system), u_des, x0, flight.t_final, dt=flight.dt, safety=barrier,
                     name="unfiltered/flight")]
    outcome = {}
    for run in runs:
        path = run.fine_states()
        distance = obstacle_distance(path)
        # A state the integrator could not follow (not finite) counts as a collision.
        broken = ~np.all(np.isfinite(path), axis=(1, 2))
        goal_error = np.linalg.norm(run.x[:, -1, :3] - np.asarray(flight.goal), axis=1)
        outcome[run.name.split("/")[0]] = {
            "collisions": int(np.sum(broken | (np.nanmin(distance, axis=1) <= 0.0))),
            "min_distance": float(np.nanmin(distance)),
            "exits_from_C": int(round(run.figures["left_C"] * len(x0))),
            "reached_goal": int(np.sum(goal_error <= GOAL_RADIUS)),
        }
    rows = [run_row(r) for r in runs]
    entry = {
        "trajectories": int(count), "seed": int(seed), "t_final": float(flight.t_final),
        "references": {"flight": "the cascade controller flying to the goal through the obstacle, blind to it"},
        "rows": rows,
        "passed": outcome["cbf_qp"]["collisions"] == 0 and rows[0]["left_C"] == 0,
        "notes": [f"cbf_qp: sampled-data CBF-QP for dt = {flight.dt:g} s over all 4 inputs, solved with Clarabel, "
                  "re-checked exactly.",
                  "flight: starts hover (zero velocities, angles, rates) uniform in the start region and in C; a "
                  "collision is a state inside the slides' obstacle rectangle (not the inflated one S keeps out)."],
        "flight": {
            "start_region": {"lo": list(flight.start_lo), "hi": list(flight.start_hi)},
            "goal": list(flight.goal), "goal_radius": GOAL_RADIUS,
            "obstacle": {"x": list(OBSTACLE[0]), "y": list(OBSTACLE[1])},
            "controller": "cascade: position PD (saturated acceleration) -> thrust and roll/pitch set points -> "
                          "attitude PD torques",
            "outcome": outcome,
        },
        "seconds": time.perf_counter() - started,
    }
    return json_safe(entry), runs


def flight_plot(runs: list, entry: dict, max_trajectories: int = 20):
    """A callable that draws the slides' two figures: x-y paths around the obstacle, and the distance to it over time."""

    def draw():
        import matplotlib.pyplot as plt
        from matplotlib.patches import Rectangle

        fig, (top, dist) = plt.subplots(1, 2, figsize=(10, 3.8))
        (x0, x1), (y0, y1) = OBSTACLE
        top.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.3", label="obstacle"))
        top.add_patch(Rectangle((x0 - 0.25, y0 - 0.25), x1 - x0 + 0.5, y1 - y0 + 0.5, fill=False, ls="--",
                                color="0.3", label="inflated (edge of S)"))
        # The view is the flight box of S (x, y) with a rim: a path that leaves it is cut at the frame and counted.
        (bx0, by0), (bx1, by1) = SAFE_LO[:2], SAFE_HI[:2]
        top.add_patch(Rectangle((bx0, by0), bx1 - bx0, by1 - by0, fill=False, ls=":", color="0.5", label="flight box of S"))
        rim = 0.4
        view = (bx0 - rim, bx1 + rim, by0 - rim, by1 + rim)
        styles = {"cbf_qp": ("tab:blue", "CBF-QP"), "unfiltered": ("tab:red", "unfiltered")}
        notes, far = [], 0.0
        for run in runs:
            key = run.name.split("/")[0]
            color, label = styles.get(key, ("k", key))
            path = run.fine_states()[:max_trajectories]
            t = np.linspace(0.0, float(run.t[-1]), path.shape[1])
            out = np.any((path[..., 0] < view[0]) | (path[..., 0] > view[1]) | (path[..., 1] < view[2])
                         | (path[..., 1] > view[3]), axis=1)
            if out.any():
                notes.append(f"{label}: {int(out.sum())} of {len(path)} paths leave this view")
            for j, p in enumerate(path):
                top.plot(p[:, 0], p[:, 1], color=color, lw=0.8, alpha=0.7, label=label if j == 0 else None)
                d = obstacle_distance(p)
                far = max(far, float(np.max(d[np.all((p[:, :2] >= (view[0], view[2])) & (p[:, :2] <= (view[1], view[3])),
                                                     axis=1)], initial=0.0)))
                dist.plot(t, d, color=color, lw=0.8, alpha=0.7, label=label if j == 0 else None)
        goal = entry["flight"]["goal"]
        top.plot(goal[0], goal[1], "k*", ms=10, label="goal")
        top.set(xlabel="x [m]", ylabel="y [m]", title="flight past the obstacle (top view)", aspect="equal",
                xlim=view[:2], ylim=view[2:])
        top.legend(fontsize=7, loc="upper left")
        if notes:
            top.text(0.99, 0.01, "\n".join(notes), transform=top.transAxes, ha="right", va="bottom", fontsize=7)
        dist.axhline(0.0, color="0.3", lw=0.8)
        dist.set(xlabel="t [s]", ylabel="distance to obstacle [m]", title="distance to the obstacle (within the view)",
                 ylim=(-0.05, 1.1 * max(far, 0.5)))
        dist.legend(fontsize=7)
        fig.tight_layout()
        return fig

    return draw
