"""The SOS alternation's rays (learner/sos.py, ``Rays``): the size measure against closed-form volumes, and the
objective points that see a set the grid cannot resolve (the 6-D case where the grid's ~2000 points hold none)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.special

from learner.sos import Rays, SOSConfig, objective_points, objective_points_for, set_size, sos_data
from pcbf_verify.polynomial import p_add, p_const, p_mul, p_scale, p_var
from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope, box_constraints, soft_min


def integrators(n: int) -> ControlAffineSystem:
    """x' = u (n states, n inputs in [-1, 1]), S = [-1, 1]^n inside X = [-2, 2]^n: features y = x / 2."""
    x = ca.SX.sym("x", n)
    return ControlAffineSystem(
        name=f"integrators{n}", x=x, f=ca.SX.zeros(n), g=ca.SX.eye(n),
        h=soft_min(box_constraints(x, [-1.0] * n, [1.0] * n, range(n)), 20.0),
        state_lo=(-2.0,) * n, state_hi=(2.0,) * n, inputs=InputPolytope.box([-1.0] * n, [1.0] * n),
        state_names=tuple(f"x{i}" for i in range(n)), input_names=tuple(f"u{i}" for i in range(n)),
        safe_box=((-1.0,) * n, (1.0,) * n), reference=f"tests.learner.test_sos_rays:integrators{n}",
    )


def ellipsoid(n: int, axes) -> dict:
    """b = 1 - sum (x_i / a_i)^2 in the features y = x / 2."""
    b = p_const(1.0, n)
    for i, a in enumerate(axes):
        y = p_var(i, n)
        b = p_add(b, p_scale(p_mul(y, y), -4.0 / a**2))
    return b


def ball_share(n: int, axes) -> float:
    """vol of the ellipsoid / vol [-1, 1]^n, in closed form."""
    return np.pi ** (n / 2) / scipy.special.gamma(n / 2 + 1) * float(np.prod(axes)) / 2**n


def test_the_rays_measure_a_ball_exactly_in_6d():
    system = integrators(6)
    data = sos_data(system, 0.0)
    rays = Rays(system, data, 64)
    b = ellipsoid(6, [0.5] * 6)
    assert np.allclose(rays.radii(b), 0.5, atol=1e-6)
    assert rays.fraction(b) == pytest.approx(ball_share(6, [0.5] * 6), rel=1e-5)


def test_the_rays_measure_an_ellipse_and_a_set_that_fills_the_box():
    system = integrators(2)
    data = sos_data(system, 0.0)
    rays = Rays(system, data, 4096)
    assert rays.fraction(ellipsoid(2, [0.9, 0.3])) == pytest.approx(ball_share(2, [0.9, 0.3]), rel=0.03)
    # b > 0 on the whole box: every ray runs to the face, and the box (star-shaped about its centre) is all of it.
    full = p_const(1.0, 2)
    assert np.allclose(rays.radii(full), rays.edge) and rays.fraction(full) == pytest.approx(1.0, rel=0.03)
    # b < 0 at the equilibrium: size 0, and no point to push at.
    empty = p_const(-1.0, 2)
    assert rays.fraction(empty) == 0.0 and len(rays.points(empty)) == 0


def test_a_set_the_grid_cannot_see_gets_points_from_the_rays():
    system = integrators(6)
    data = sos_data(system, 0.0)
    config = SOSConfig(degree=2)
    grid = objective_points(system, data, config.points)
    rays = Rays(system, data, config.rays)
    small = ellipsoid(6, [0.3] * 6)
    # The grid (4 points per axis, at +-0.25 and +-0.75) holds no point of a ball of radius 0.3 in 6-D ...
    size, on_grid, grid_share, ray_share = set_size(small, grid, rays, config.least_points)
    assert grid_share == 0.0 and not on_grid and size == ray_share == pytest.approx(ball_share(6, [0.3] * 6), rel=1e-5)
    # ... so the objective's points come from the rays, just outside the set and inside the box.
    points, source = objective_points_for(small, grid, rays, config.band, config.least_points)
    assert source == "rays" and len(points) >= config.rays
    y = points[:, :6]
    radius = np.linalg.norm(2 * y, axis=1)  # the state's distance from the equilibrium
    assert np.all(radius > 0.3) and np.all(radius <= 0.3 * 1.5 + 1e-9) and np.all(np.abs(2 * y) <= 1 + 1e-9)
    # A set the grid resolves keeps the grid's points near it, as before the rays.
    large = ellipsoid(6, [1.0] * 6)
    points, source = objective_points_for(large, grid, rays, config.band, config.least_points)
    assert source == "grid" and len(points) >= config.least_points
    assert set_size(large, grid, rays, config.least_points)[1]


def drifting_angle() -> ControlAffineSystem:
    """theta' = r, r' = -r + u, theta periodic: f and g never take sin or cos of theta (the attack's rotor, at rest)."""
    x = ca.SX.sym("x", 2)
    return ControlAffineSystem(
        name="drifting_angle", x=x, f=ca.vertcat(x[1], -x[1]), g=ca.vertcat(0, 1),
        h=soft_min(box_constraints(x, [-1.0], [1.0], [1]), 20.0),
        state_lo=(-np.pi, -2.0), state_hi=(np.pi, 2.0), inputs=InputPolytope.box([-0.5], [0.5]),
        state_names=("theta", "r"), input_names=("u",), periodic=(True, False), safe_box=((-np.pi, -1.0), (np.pi, 1.0)),
        reference="tests.learner.test_sos_rays:drifting_angle",
    )


def test_every_periodic_state_is_an_angle_of_the_sos_features():
    # A polynomial in the plain angle would not be 2 pi periodic (the certifier refuses such a barrier), so the
    # periodic state enters as sin and cos even where the dynamics are polynomial in it.
    data = sos_data(drifting_angle(), 0.0)
    assert data.fmap.trig == (True, False) and data.fmap.count == 3 and data.ideal
