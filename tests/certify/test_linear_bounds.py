"""Linear bound propagation (pcbf_verify/ops/linear.py): sound on sampled values, tighter than intervals on small boxes.

Both the interval bounds (certify.interval.barrier_bounds) and the linear bounds
(Barrier.linear_bounds) must contain h_theta and every c_v at points sampled in each box,
evaluated by barrier.evaluate (torch float64, independent of both bound codes).  Random
networks cover the three activations, widths 8-32, depths 1-3, a periodic state, and
adversarial weights: saturated activations (pre-activations far beyond +-20), tiny and
huge weights.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from certify.interval import barrier_bounds
from pcbf_verify.barrier import AnalyticBarrier, NeuralBarrier
from pcbf_verify.interval import Interval, cos, sin
from pcbf_verify.ops import ACTIVATIONS
from pcbf_verify.ops.activations import chord_relaxation
from pcbf_verify.systems import get_system
from tests.helpers import periodic_pendulum

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SYSTEMS = {"double_integrator": get_system("double_integrator"), "periodic": periodic_pendulum()}
POINTS = 64


def _tol(v: np.ndarray) -> np.ndarray:
    # barrier.evaluate is float64, not exact: a few ulps of the terms it sums.
    return 1e-10 * (1.0 + np.abs(v))


def _barrier(system, activation: str, hidden: tuple, weight_scale: float, seed: int,
             output: str = "linear") -> NeuralBarrier:
    torch.manual_seed(seed)
    barrier = NeuralBarrier(system, hidden=hidden, activation=activation, output=output)
    with torch.no_grad():
        for layer in barrier.mlp.layers:
            layer.weight.mul_(weight_scale)
            layer.bias.mul_(weight_scale)
    return barrier


def _boxes(system, rng, count: int, log_width: float):
    width = (system.hi - system.lo) * 10.0**log_width * rng.uniform(0.5, 1.0, (count, system.n))
    centre = system.lo + (system.hi - system.lo) * rng.random((count, system.n))
    return centre - width / 2, centre + width / 2


def _check_contains(barrier, lo, hi, rng):
    K, n = lo.shape
    x = lo[:, None, :] + (hi - lo)[:, None, :] * rng.random((K, POINTS, n))
    x[:, 0], x[:, 1] = lo, hi  # the corners too
    ev = barrier.evaluate(x.reshape(-1, n))
    h = ev["h_theta"].reshape(K, POINTS)
    cv = ev["c_v"].reshape(K, POINTS, -1)
    lin = barrier.linear_bounds(lo, hi)
    ivb = barrier_bounds(barrier, lo, hi, level=0.0)
    for name, H, C in (("linear", lin.h_theta, lin.c_v), ("interval", ivb.h_theta, ivb.c_v)):
        assert np.all(H.lo[:, None] <= h + _tol(h)) and np.all(h <= H.hi[:, None] + _tol(h)), f"{name} h_theta"
        assert np.all(C.lo[:, None] <= cv + _tol(cv)) and np.all(cv <= C.hi[:, None] + _tol(cv)), f"{name} c_v"
    # The bound of c on {h_theta >= 0} holds at the sampled points of C.
    in_set, _ = lin.c_lower_in_set(0.0)
    c = cv.max(axis=2)
    inside = h >= 0
    assert np.all(np.where(inside, c >= in_set[:, None] - _tol(c), True)), "linear in-set bound"
    return lin, ivb


@SETTINGS
@given(
    system=st.sampled_from(sorted(SYSTEMS)),
    activation=st.sampled_from(sorted(ACTIVATIONS)),
    hidden=st.lists(st.sampled_from([8, 16, 32]), min_size=1, max_size=3).map(tuple),
    weight_scale=st.sampled_from([1.0, 1.0, 3.0, 1e-6, 100.0]),
    log_width=st.floats(-4.0, 0.0),
    seed=st.integers(0, 2**16),
    output=st.sampled_from(["linear", "softplus"]),
)
def test_linear_and_interval_bounds_contain_sampled_values(system, activation, hidden, weight_scale, log_width, seed,
                                                           output):
    sys_ = SYSTEMS[system]
    barrier = _barrier(sys_, activation, hidden, weight_scale, seed, output)
    rng = np.random.default_rng(seed)
    lo, hi = _boxes(sys_, rng, 24, log_width)
    lin, ivb = _check_contains(barrier, lo, hi, rng)


@pytest.mark.parametrize("system", sorted(SYSTEMS))
def test_linear_bounds_are_tighter_on_small_boxes_on_average(system):
    """On boxes of 1/300 of X, the mean lower bound of c and upper bound of h_theta beat the intervals' (printed)."""
    sys_ = SYSTEMS[system]
    rng = np.random.default_rng(11)
    gains_c, gains_h = [], []
    for activation in sorted(ACTIVATIONS):
        for hidden in ((16,), (32, 32), (8, 16, 8)):
            barrier = _barrier(sys_, activation, hidden, 1.0, len(gains_c))
            lo, hi = _boxes(sys_, rng, 64, -2.5)
            lin, ivb = _check_contains(barrier, lo, hi, rng)
            width_c = np.max(ivb.c_v.hi - ivb.c_v.lo, axis=1)
            gains_c.append(np.mean((np.max(lin.c_v.lo, axis=1) - np.max(ivb.c_v.lo, axis=1)) / width_c))
            gains_h.append(np.mean((ivb.h_theta.hi - lin.h_theta.hi) / (ivb.h_theta.hi - ivb.h_theta.lo)))
    print(f"\n{system}: lower bound of c raised by {100 * np.mean(gains_c):.1f}% of the interval width of c on average, "
          f"upper bound of h_theta lowered by {100 * np.mean(gains_h):.1f}% of its width")
    assert np.mean(gains_c) >= 0.0 and np.mean(gains_h) >= 0.0


@pytest.mark.parametrize("activation", sorted(ACTIVATIONS))
@pytest.mark.parametrize("scale", [1e3, 1e6])
def test_saturated_and_huge_weights_stay_sound(activation, scale):
    """Pre-activations of 1e3-1e8 (every unit saturated, softplus linear, exp far out of range): still sound."""
    system = SYSTEMS["double_integrator"]
    barrier = _barrier(system, activation, (16, 16), 1.0, 7)
    with torch.no_grad():
        barrier.mlp.layers[0].weight.mul_(scale)
    rng = np.random.default_rng(3)
    for log_width in (-5.0, -2.0, 0.0):
        lo, hi = _boxes(system, rng, 32, log_width)
        lin, _ = _check_contains(barrier, lo, hi, rng)
        assert np.all(lin.h_theta.lo <= lin.h_theta.hi)


@pytest.mark.parametrize("activation", sorted(ACTIVATIONS))
@pytest.mark.parametrize("order", [0, 1])
def test_activation_relaxations_enclose_the_function(activation, order):
    """a y + b_lo <= sigma^(order)(y) <= a y + b_hi on dense samples of random, huge and unbounded intervals."""
    act = ACTIVATIONS[activation]
    rng = np.random.default_rng(order)
    lo = np.concatenate([rng.normal(0, 3, 200), [-1e300, -50.0, 30.0, -np.inf, -1e-300, 0.0]])
    hi = lo + np.concatenate([10.0 ** rng.uniform(-12, 2, 200), [2e300, 100.0, 1e6, 1.0, 2e-300, 0.0]])
    hi[-3] = np.inf
    a, b_lo, b_hi = act.linear_relaxation(lo, hi, order)
    fn = act.numpy if order == 0 else act.numpy_derivative
    finite_hi = np.where(np.isfinite(hi), hi, 1e308)
    finite_lo = np.where(np.isfinite(lo), lo, -1e308)
    t = np.linspace(0, 1, 2001)
    y = finite_lo[:, None] * (1 - t) + finite_hi[:, None] * t  # no overflow: each term is within the range
    y = np.minimum(np.maximum(y, finite_lo[:, None]), finite_hi[:, None])
    with np.errstate(all="ignore"):
        v = fn(y)
        low, high = a[:, None] * y + b_lo[:, None], a[:, None] * y + b_hi[:, None]
    ok = np.isfinite(v)
    slack = 1e-12 * (1 + np.abs(a[:, None] * y)) + 1e-15
    assert np.all(~ok | (low <= v + slack)) and np.all(~ok | (v <= high + slack))


def test_sine_relaxation_encloses_sine():
    """The relaxation of a periodic feature (sin over wide and narrow angle ranges)."""
    rng = np.random.default_rng(0)
    lo = rng.uniform(-7, 7, 300)
    hi = lo + 10.0 ** rng.uniform(-10, 1.2, 300)
    a, b_lo, b_hi = chord_relaxation(lambda Y: (sin(Y), cos(Y)), lo, hi)
    y = lo[:, None] + (hi - lo)[:, None] * np.linspace(0, 1, 3001)
    assert np.all(a[:, None] * y + b_lo[:, None] <= np.sin(y) + 1e-12)
    assert np.all(np.sin(y) <= a[:, None] * y + b_hi[:, None] + 1e-12)
    assert isinstance(Interval(lo, hi), Interval)


def test_analytic_barrier_has_no_linear_bounds():
    system = SYSTEMS["double_integrator"]
    assert AnalyticBarrier(system, system.h).linear_bounds(system.lo[None], system.hi[None]) is None
