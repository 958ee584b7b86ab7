"""The planar quadrotor of the catalog: its dynamics against an independent numpy form, S inside X, S not invariant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcbf_verify.errors import InputError
from pcbf_verify.systems import CATALOG, get_system

MASS, INERTIA, LENGTH, GRAVITY = 0.486, 0.00383, 0.25, 9.81


@pytest.fixture(scope="module")
def quad():
    return get_system("planar_quadrotor")


def _xdot(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Yang et al. (ICML 2024) quadrotor2d, written out in numpy."""
    phi = x[:, 2]
    total = u[:, 0] + u[:, 1]
    return np.stack([x[:, 3], x[:, 4], x[:, 5], -np.sin(phi) * total / MASS, np.cos(phi) * total / MASS - GRAVITY,
                     LENGTH * (u[:, 0] - u[:, 1]) / INERTIA], axis=1)


def test_dynamics_and_limits_are_the_documented_ones(quad):
    assert "planar_quadrotor" in CATALOG and quad.n == 6 and quad.m == 2 and not any(quad.periodic)
    assert quad.inputs.is_box and np.allclose(quad.inputs.lo, 0) and np.allclose(quad.inputs.hi, MASS * GRAVITY)
    rng = np.random.default_rng(0)
    x = quad.sample_box(rng, 300)
    u = rng.uniform(0, MASS * GRAVITY, size=(300, 2))
    ev = quad.evaluate(x)
    np.testing.assert_allclose(ev["f"] + np.einsum("nij,nj->ni", ev["g"], u), _xdot(x, u), rtol=1e-12, atol=1e-12)


def test_h_is_inside_s_and_negative_on_the_faces_of_x(quad):
    rng = np.random.default_rng(1)
    sample = quad.sample_box(rng, 50_000)
    inside = quad.h_values(sample) >= 0
    assert inside.any() and quad.in_true_safe_set(sample[inside]).all()
    for axis in range(6):
        for face in (quad.lo[axis], quad.hi[axis]):
            pts = quad.sample_box(rng, 2000)
            pts[:, axis] = face
            assert quad.h_values(pts).max() < 0


def test_s_is_not_invariant_under_the_input_limits(quad):
    """Falling at 1.2 m/s just above the floor: even full level thrust (deceleration g) cannot stop before z = 0."""
    z0, vz0 = 0.05, -1.2
    assert quad.h_values(np.array([[0.0, z0, 0.0, 0.0, vz0, 0.0]]))[0] >= 0  # the state is in {h >= 0}
    # Best case: level attitude, both rotors at full thrust, net upward acceleration g.
    stop = vz0**2 / (2 * GRAVITY)
    assert z0 - stop < 0 and math.isclose(2 * MASS * GRAVITY / MASS - GRAVITY, GRAVITY)


def test_bad_parameters_are_refused():
    with pytest.raises(InputError, match="positive"):
        get_system("planar_quadrotor", {"mass": 0.0})
