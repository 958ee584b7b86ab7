"""User systems written in their own module, e.g. ``examples.user_systems:damped_cart``.

This is the worked example of docs/systems.md: a cart on a rail with viscous
friction, p' = v, v' = -c v + u, pushed by a bounded force |u| <= u_max, that
must stay in the box |p| <= p_max, |v| <= v_max.  Beside it: the same cart with two inputs in a hexagon
(``damped_cart_polytope``), a jerk-limited triple integrator (3 states, ``triple_integrator``), a forced
Van der Pol oscillator (``van_der_pol``), a car keeping its lane (``lane_keeping``, heading periodic, with its
kernel in closed form) and the same car on a ring road (``ring_road``, 3 states, the same kernel), the last four as a
new user would try the defaults (docs/training.md, "Systems the catalog does not have", "A smooth barrier can cut C").
Two more are parts of the Dubins car, for the diagnosis of its 3-D training (docs/training.md, "Which part of the
Dubins car fails"; ``benchmarks/dubins_walls.py``): its square arena without the disc (``walled_arena``) and the car
inside a round wall (``round_arena``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from pcbf_verify.systems import ControlAffineSystem, InputPolytope, box_constraints, soft_min


def damped_cart(
    friction: float = 0.5,
    u_max: float = 1.0,
    p_max: float = 2.0,
    v_max: float = 1.5,
    sharpness: float = 20.0,
) -> ControlAffineSystem:
    """Return the damped cart p' = v, v' = -c v + u with S = [-p_max, p_max] x [-v_max, v_max]."""
    if not (friction >= 0 and u_max > 0 and p_max > 0 and v_max > 0):
        # Raised as ValueError; get_system turns it into one InputError line for the user.
        raise ValueError("damped_cart needs friction >= 0 and positive u_max, p_max, v_max")
    x = ca.SX.sym("x", 2)
    v = x[1]  # velocity; the position x[0] enters only h
    # h is the soft-min of the normalized faces of S: never above the true minimum,
    # so {h >= 0} lies inside S, and h < 0 on the faces of X (X is S grown by 25 %).
    h = soft_min(box_constraints(x, [-p_max, -v_max], [p_max, v_max], [0, 1]), sharpness)

    def true_safe(z: np.ndarray) -> np.ndarray:
        return (np.abs(z[:, 0]) <= p_max) & (np.abs(z[:, 1]) <= v_max)

    def stopping_distance(speed: np.ndarray) -> np.ndarray:
        # Full braking, v' = -c v - u_max: distance = int_0^speed v dv / (c v + u_max).
        if friction == 0:
            return speed**2 / (2 * u_max)
        return speed / friction - u_max / friction**2 * np.log1p(friction * speed / u_max)

    def kernel(z: np.ndarray) -> np.ndarray:
        # Viable iff full braking stops before the wall (the input also holds |v| <= v_max).
        p, v = z[:, 0], z[:, 1]
        reach = stopping_distance(np.abs(v))
        return true_safe(z) & np.where(v >= 0, p + reach <= p_max, p - reach >= -p_max)

    # Area: integrate the admissible position band over v (an ordinary quadrature).
    speeds = np.linspace(-v_max, v_max, 20001)
    width = np.clip(2 * p_max - stopping_distance(np.abs(speeds)), 0.0, None)
    area = float(np.trapezoid(width, speeds))

    return ControlAffineSystem(
        name="damped_cart",
        x=x,
        f=ca.vertcat(v, -friction * v),
        g=ca.vertcat(0, 1),
        h=h,
        state_lo=(-1.25 * p_max, -1.25 * v_max),
        state_hi=(1.25 * p_max, 1.25 * v_max),
        inputs=InputPolytope.box([-u_max], [u_max]),
        state_names=("p", "v"),
        input_names=("u",),
        # Every argument goes into params: the model file stores them and the
        # loader rebuilds the system from them, so the fingerprint must see them all.
        params={
            "friction": float(friction),
            "u_max": float(u_max),
            "p_max": float(p_max),
            "v_max": float(v_max),
            "sharpness": float(sharpness),
        },
        safe_set=f"|p| <= {p_max}, |v| <= {v_max}",
        true_safe=true_safe,
        kernel=kernel,
        kernel_area=area,
        kernel_description="full braking stops before the wall: p + d(v) <= p_max (v >= 0), mirrored",
        safe_box=((-p_max, -v_max), (p_max, v_max)),
        notes="worked example of a user system (docs/systems.md)",
    )


def damped_cart_polytope(friction: float = 0.5, sharpness: float = 20.0) -> ControlAffineSystem:
    """Return a two-input damped cart whose input set is a hexagon given by half-spaces A u <= b."""
    x = ca.SX.sym("x", 2)
    v = x[1]  # velocity; the position x[0] enters only h
    h = soft_min(box_constraints(x, [-2.0, -1.5], [2.0, 1.5], [0, 1]), sharpness)
    # Two thrusters on one axis; their combined and differential use is limited.
    A = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [-1, -1]], dtype=float)
    b = np.array([1, 1, 1, 1, 1.5, 1.5])
    return ControlAffineSystem(
        name="damped_cart_polytope",
        x=x,
        f=ca.vertcat(v, -friction * v),
        g=ca.horzcat(ca.vertcat(0, 1), ca.vertcat(0, 0.5)),
        h=h,
        state_lo=(-2.5, -2.0),
        state_hi=(2.5, 2.0),
        inputs=InputPolytope.from_halfspaces(A, b),
        state_names=("p", "v"),
        input_names=("u1", "u2"),
        params={"friction": float(friction), "sharpness": float(sharpness)},
        safe_set="|p| <= 2, |v| <= 1.5",
        safe_box=((-2.0, -1.5), (2.0, 1.5)),
    )


def triple_integrator(u_max: float = 1.0, bound: float = 1.0, sharpness: float = 20.0) -> ControlAffineSystem:
    """Return the jerk-limited triple integrator p' = v, v' = a, a' = u, |u| <= u_max, with S = {|p|, |v|, |a| <= bound}.

    A 3-state example: S is not invariant (at p = bound with v > 0 no jerk stops the motion in time), and no closed-form
    kernel is given, so coverage is measured against the Hamilton-Jacobi kernel (``--kernel hj``).
    """
    if not (u_max > 0 and bound > 0):
        raise ValueError("triple_integrator needs positive u_max and bound")
    x = ca.SX.sym("x", 3)
    h = soft_min(box_constraints(x, [-bound] * 3, [bound] * 3, [0, 1, 2]), sharpness)
    return ControlAffineSystem(
        name="triple_integrator",
        x=x,
        f=ca.vertcat(x[1], x[2], 0),
        g=ca.vertcat(0, 0, 1),
        h=h,
        state_lo=(-1.25 * bound,) * 3,  # X: S grown by 25 %, so h < 0 on its faces
        state_hi=(1.25 * bound,) * 3,
        inputs=InputPolytope.box([-u_max], [u_max]),
        state_names=("p", "v", "a"),
        input_names=("u",),
        params={"u_max": float(u_max), "bound": float(bound), "sharpness": float(sharpness)},
        true_safe=lambda z: np.all(np.abs(np.atleast_2d(z)) <= bound, axis=1),
        safe_box=((-bound,) * 3, (bound,) * 3),
    )


def van_der_pol(mu: float = 1.0, u_max: float = 1.0, bound: float = 1.5, sharpness: float = 20.0) -> ControlAffineSystem:
    """Return the forced Van der Pol oscillator x1' = x2, x2' = -x1 + mu (1 - x1^2) x2 + u, S = {|x1|, |x2| <= bound}.

    Nonlinear drift whose limit cycle leaves S: for large |x2| the input cannot hold the state in the box.
    """
    if not (mu >= 0 and u_max > 0 and bound > 0):
        raise ValueError("van_der_pol needs mu >= 0 and positive u_max and bound")
    x = ca.SX.sym("x", 2)
    h = soft_min(box_constraints(x, [-bound, -bound], [bound, bound], [0, 1]), sharpness)
    return ControlAffineSystem(
        name="van_der_pol",
        x=x,
        f=ca.vertcat(x[1], -x[0] + mu * (1 - x[0] ** 2) * x[1]),
        g=ca.vertcat(0, 1),
        h=h,
        state_lo=(-1.25 * bound, -1.25 * bound),
        state_hi=(1.25 * bound, 1.25 * bound),
        inputs=InputPolytope.box([-u_max], [u_max]),
        state_names=("x1", "x2"),
        input_names=("u",),
        params={"mu": float(mu), "u_max": float(u_max), "bound": float(bound), "sharpness": float(sharpness)},
        true_safe=lambda z: np.all(np.abs(np.atleast_2d(z)) <= bound, axis=1),
        safe_box=((-bound, -bound), (bound, bound)),
    )


def _lane_kernel(half_width: float, radius: float):
    """The lane's viability kernel on points (N, 2) of (y, psi): inside the lane, and the wall ahead at least
    R (1 - |cos psi|) away (turning parallel to it the shorter way at full rate)."""

    def kernel(z: np.ndarray) -> np.ndarray:
        z = np.atleast_2d(z)
        y, s, c = z[:, 0], np.sin(z[:, 1]), np.abs(np.cos(z[:, 1]))
        ahead = np.where(s > 0, half_width - y, np.where(s < 0, half_width + y, np.inf))  # distance to the wall ahead
        return (np.abs(y) <= half_width) & (ahead >= radius * (1 - c))

    return kernel


def _lane_checked(speed: float, u_max: float, half_width: float, name: str) -> float:
    """The turning radius, or ValueError for settings the closed-form kernel does not cover."""
    if not (speed > 0 and u_max > 0 and half_width > 0):
        raise ValueError(f"{name} needs positive speed, u_max and half_width")
    if speed / u_max > 2 * half_width:
        raise ValueError(f"{name}'s closed-form kernel needs the turning radius speed / u_max <= 2 half_width")
    return speed / u_max


def lane_keeping(speed: float = 1.0, u_max: float = 1.0, half_width: float = 1.0,
                 sharpness: float = 20.0) -> ControlAffineSystem:
    """Return a car keeping its lane: y' = v sin(psi), psi' = u, |u| <= u_max, S = {|y| <= w}, the heading periodic.

    The Dubins car's wall in two states (no position along the lane).  Its viability kernel is in closed form: heading
    toward a wall (sin psi > 0 for the upper one) the car must turn parallel to it by the shorter way at full rate,
    which brings it R (1 - |cos psi|) closer (R = v / u_max, the turning radius), so K = {|y| <= w and the distance to
    the wall ahead is at least R (1 - |cos psi|)}; area 4 pi w - 2 R (pi - 2) (for R <= 2 w).  Its boundary has a
    ridge at the heading straight at each wall, where both turning directions are equally good.
    """
    radius = _lane_checked(speed, u_max, half_width, "lane_keeping")
    x = ca.SX.sym("x", 2)
    h = soft_min(box_constraints(x, [-half_width], [half_width], [0]), sharpness)

    def true_safe(z: np.ndarray) -> np.ndarray:
        return np.abs(np.atleast_2d(z)[:, 0]) <= half_width

    return ControlAffineSystem(
        name="lane_keeping",
        x=x,
        f=ca.vertcat(speed * ca.sin(x[1]), 0),
        g=ca.vertcat(0, 1),
        h=h,
        state_lo=(-1.25 * half_width, -np.pi),  # X: the lane grown by 25 %; one turn of heading
        state_hi=(1.25 * half_width, np.pi),
        inputs=InputPolytope.box([-u_max], [u_max]),
        state_names=("y", "psi"),
        input_names=("u",),
        periodic=(False, True),
        params={"speed": float(speed), "u_max": float(u_max), "half_width": float(half_width),
                "sharpness": float(sharpness)},
        safe_set=f"|y| <= {half_width}",
        true_safe=true_safe,
        kernel=_lane_kernel(half_width, radius),
        kernel_area=float(4 * np.pi * half_width - 2 * radius * (np.pi - 2)),
        kernel_description="turning parallel to the wall ahead the shorter way: its distance >= R (1 - |cos psi|)",
        safe_box=((-half_width, -np.pi), (half_width, np.pi)),
        notes="the Dubins car's wall in two states (docs/training.md)",
    )


def ring_road(speed: float = 1.0, u_max: float = 1.0, half_width: float = 1.0,
              sharpness: float = 20.0) -> ControlAffineSystem:
    """Return the lane-keeping car on a ring road: s' = v cos(psi), y' = v sin(psi), psi' = u, S = {|y| <= w}.

    The position s along the road is periodic (X spans 2 pi of it) and enters neither h nor the dynamics of y and psi,
    so the kernel is the lane's (``lane_keeping``) at every s, volume 2 pi times its area.  A 3-state system with a
    kernel in closed form whose every slice the 2-D learner certifies; the defaults certify it since the network's
    weights on s (outside ``relevant_states``) start at zero (docs/training.md, "A smooth barrier can cut C").
    """
    radius = _lane_checked(speed, u_max, half_width, "ring_road")
    x = ca.SX.sym("x", 3)
    h = soft_min(box_constraints(x, [-half_width], [half_width], [1]), sharpness)
    lane = _lane_kernel(half_width, radius)
    return ControlAffineSystem(
        name="ring_road",
        x=x,
        f=ca.vertcat(speed * ca.cos(x[2]), speed * ca.sin(x[2]), 0),
        g=ca.vertcat(0, 0, 1),
        h=h,
        state_lo=(-np.pi, -1.25 * half_width, -np.pi),
        state_hi=(np.pi, 1.25 * half_width, np.pi),
        inputs=InputPolytope.box([-u_max], [u_max]),
        state_names=("s", "y", "psi"),
        input_names=("u",),
        periodic=(True, False, True),
        params={"speed": float(speed), "u_max": float(u_max), "half_width": float(half_width),
                "sharpness": float(sharpness)},
        safe_set=f"|y| <= {half_width}",
        true_safe=lambda z: np.abs(np.atleast_2d(z)[:, 1]) <= half_width,
        kernel=lambda z: lane(np.atleast_2d(z)[:, 1:]),
        kernel_area=float(2 * np.pi * (4 * np.pi * half_width - 2 * radius * (np.pi - 2))),
        kernel_description="the lane's kernel at every position s along the ring",
        safe_box=((-np.pi, -half_width, -np.pi), (np.pi, half_width, np.pi)),
        notes="the lane-keeping car with its position along a ring road (docs/training.md)",
    )


def _car(x, speed: float, u_max: float, size: float, margin: float, name: str) -> dict:
    """The Dubins car's dynamics, inputs and state layout (x, y, theta; theta periodic) for ControlAffineSystem."""
    if not (speed > 0 and u_max > 0 and size > 0 and margin > 0):
        raise ValueError(f"{name} needs positive speed, u_max, size and margin")
    return {"f": ca.vertcat(speed * ca.cos(x[2]), speed * ca.sin(x[2]), 0), "g": ca.vertcat(0, 0, 1),
            "inputs": InputPolytope.box([-u_max], [u_max]), "state_names": ("x", "y", "theta"),
            "input_names": ("u",), "periodic": (False, False, True)}


def walled_arena(speed: float = 1.0, u_max: float = 1.0, arena: float = 4.0, margin: float = 0.25,
                 sharpness: float = 20.0) -> ControlAffineSystem:
    """Return the Dubins car (``dubins_car``) in its square arena without the disc: x' = v cos(theta),
    y' = v sin(theta), theta' = u, |u| <= u_max, S = [0, arena]^2, the heading periodic.

    A diagnostic of issue 12 (docs/training.md, "Which part of the Dubins car fails"): the four walls alone, whose
    kernel (from ``--kernel hj``) has the lane's ridge along each wall and the corners between them.
    """
    x = ca.SX.sym("x", 3)
    car = _car(x, speed, u_max, arena, margin, "walled_arena")
    h = soft_min(box_constraints(x, [0.0, 0.0], [arena, arena], [0, 1]), sharpness)

    def true_safe(z: np.ndarray) -> np.ndarray:
        z = np.atleast_2d(z)
        return np.all((z[:, :2] >= 0) & (z[:, :2] <= arena), axis=1)

    return ControlAffineSystem(
        name="walled_arena",
        x=x,
        h=h,
        state_lo=(-margin, -margin, -np.pi),
        state_hi=(arena + margin, arena + margin, np.pi),
        **car,
        params={"speed": float(speed), "u_max": float(u_max), "arena": float(arena), "margin": float(margin),
                "sharpness": float(sharpness)},
        safe_set=f"0 <= x, y <= {arena:g}",
        true_safe=true_safe,
        safe_box=((0.0, 0.0, -np.pi), (arena, arena, np.pi)),
        notes="the Dubins car's arena without its disc (docs/training.md)",
    )


def round_arena(speed: float = 1.0, u_max: float = 1.0, radius: float = 2.0,
                margin: float = 0.25) -> ControlAffineSystem:
    """Return the Dubins car inside a round wall: S = {x^2 + y^2 <= radius^2}, h = (radius^2 - x^2 - y^2) / radius^2.

    A diagnostic of issue 12: one curved wall and no corners.  The system is symmetric under rotations about the
    centre, so its kernel depends only on the distance to the centre and the heading's angle from the radial
    direction: a 2-D problem like ``lane_keeping`` written in Cartesian states.
    """
    x = ca.SX.sym("x", 3)
    car = _car(x, speed, u_max, radius, margin, "round_arena")
    h = (radius**2 - x[0] ** 2 - x[1] ** 2) / radius**2
    reach = radius + margin

    def true_safe(z: np.ndarray) -> np.ndarray:
        z = np.atleast_2d(z)
        return z[:, 0] ** 2 + z[:, 1] ** 2 <= radius**2

    return ControlAffineSystem(
        name="round_arena",
        x=x,
        h=h,
        state_lo=(-reach, -reach, -np.pi),
        state_hi=(reach, reach, np.pi),
        **car,
        params={"speed": float(speed), "u_max": float(u_max), "radius": float(radius), "margin": float(margin)},
        safe_set=f"x^2 + y^2 <= {radius:g}^2",
        true_safe=true_safe,
        safe_box=((-radius, -radius, -np.pi), (radius, radius, np.pi)),
        notes="the Dubins car inside a round wall (docs/training.md)",
    )


def _braking_kernel(p: np.ndarray, v: np.ndarray, bound: float, u_max: float) -> np.ndarray:
    """The double integrator's viability kernel on |p|, |v| <= bound: it can brake at u_max before the wall ahead."""
    inside = (np.abs(p) <= bound) & (np.abs(v) <= bound)
    return inside & np.where(v >= 0, p <= bound - v**2 / (2 * u_max), p >= -bound + v**2 / (2 * u_max))


def point_mass(u_max: float = 0.5, bound: float = 1.0, sharpness: float = 20.0) -> ControlAffineSystem:
    """Return a point mass in a square, pushed in x and y: p' = v, v' = u, u in [-u_max, u_max]^2, 4 states.

    S = {|p_x|, |p_y|, |v_x|, |v_y| <= bound}.  The two axes are independent double integrators, so the viability
    kernel is the product of theirs (in closed form: brake at u_max before the wall ahead), volume the square of the
    double integrator's area 2 (2 L v* - v*^3 / (6 a)), v* = min(L, 2 sqrt(a L)).  A 4-state system with an exact
    soundness oracle, the planar quadrotor's position and velocity without its attitude.
    """
    if not (u_max > 0 and bound > 0):
        raise ValueError("point_mass needs positive u_max and bound")
    x = ca.SX.sym("x", 4)
    h = soft_min(box_constraints(x, [-bound] * 4, [bound] * 4, [0, 1, 2, 3]), sharpness)
    v_star = min(bound, 2.0 * np.sqrt(u_max * bound))
    area = 2.0 * (2.0 * bound * v_star - v_star**3 / (6.0 * u_max))

    def kernel(z: np.ndarray) -> np.ndarray:
        z = np.atleast_2d(z)
        return _braking_kernel(z[:, 0], z[:, 2], bound, u_max) & _braking_kernel(z[:, 1], z[:, 3], bound, u_max)

    return ControlAffineSystem(
        name="point_mass",
        x=x,
        f=ca.vertcat(x[2], x[3], 0, 0),
        g=ca.vertcat(ca.horzcat(0, 0), ca.horzcat(0, 0), ca.horzcat(1, 0), ca.horzcat(0, 1)),
        h=h,
        state_lo=(-1.25 * bound,) * 4,  # X: S grown by 25 %, so h < 0 on its faces
        state_hi=(1.25 * bound,) * 4,
        inputs=InputPolytope.box([-u_max, -u_max], [u_max, u_max]),
        state_names=("px", "py", "vx", "vy"),
        input_names=("ux", "uy"),
        params={"u_max": float(u_max), "bound": float(bound), "sharpness": float(sharpness)},
        safe_set=f"|px|, |py|, |vx|, |vy| <= {bound:g}",
        true_safe=lambda z: np.all(np.abs(np.atleast_2d(z)) <= bound, axis=1),
        kernel=kernel,
        kernel_area=float(area**2),
        kernel_description=f"each axis brakes at {u_max:g} before the wall ahead: p <= L - v^2/(2a) (v >= 0), mirrored",
        safe_box=((-bound,) * 4, (bound,) * 4),
    )
