"""benchmarks/hj_start.py's checks against closed forms: the condition of a grid value function and the shares."""

import numpy as np
import pytest

from benchmarks.hj_start import check, grid_condition, scaled_inputs
from pcbf_verify.groundtruth.grid import GroundTruth
from pcbf_verify.systems import get_system


def test_grid_condition_of_an_affine_value_is_its_closed_form():
    system = get_system("double_integrator")
    axes = tuple(np.linspace(lo, hi, 21) for lo, hi in zip(system.lo, system.hi))
    a, b = np.array([0.3, -0.7]), 0.2
    X, V_ = np.meshgrid(*axes, indexing="ij")
    gt = GroundTruth(axes=axes, values=a[0] * X + a[1] * V_ + b, source="hj", periodic=(False, False))
    x = np.random.default_rng(0).uniform(system.lo, system.hi, size=(500, 2))
    got = grid_condition(system, gt, x)
    ev = system.evaluate(x)
    lf = ev["f"] @ a
    lg = np.einsum("i,nim->nm", a, ev["g"])
    V = x @ a + b
    want = (lf[:, None] + lg @ system.inputs.vertices.T).max(axis=1) + V
    np.testing.assert_allclose(got["h_theta"], V, atol=1e-9)
    np.testing.assert_allclose(got["c"], want, atol=1e-9)


def test_check_counts_shares_of_the_kernel_and_of_c():
    kernel = np.array([True, True, True, True, False, False])
    ev = {"h_theta": np.array([1.0, 0.5, -1.0, 0.2, 0.1, -0.3]), "c": np.array([0.1, -0.2, -5.0, 0.3, -0.1, 1.0])}
    row = check(None, kernel, ev)
    assert row["coverage"] == pytest.approx(3 / 4)  # three of the four kernel points are in C
    assert row["leak"] == pytest.approx(1 / 4)  # one point of C outside the kernel, against the kernel's four
    assert row["violating"] == pytest.approx(2 / 4)  # c < 0 at two of C's four points (not at the one outside C)
    assert row["min_c"] == pytest.approx(-0.2)


def test_scaled_inputs_scale_u_about_zero_and_keep_the_system_otherwise():
    system = get_system("dubins_car")
    smaller = scaled_inputs(system, 0.8)
    np.testing.assert_allclose(np.sort(smaller.inputs.vertices[:, 0]), [-0.8, 0.8])
    assert smaller.name != system.name and smaller.n == system.n
    assert scaled_inputs(system, 1.0) is system
