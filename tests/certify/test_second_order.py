"""The second-order form (certify/second_order.py) and the third-order enclosures under it.

Independent truth: CasADi's own derivatives of the exported barrier (ca.hessian / ca.jacobian of
h_theta and of c_v = grad h_theta . (f + g v) + gamma h_theta), evaluated at points sampled in each
box, must lie in the enclosures; the quadratic decision must never prove a box holding a point that
barrier.evaluate (torch float64) shows violating, nor call a box outside that holds a point of C.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from certify.prove import prove
from certify.second_order import available, decide_second_order, fourth_available, hessian_enclosures, subdivisions
from pcbf_verify.barrier import Alpha, NeuralBarrier
from pcbf_verify.checkpoint import load_model
from pcbf_verify.interval import Interval
from pcbf_verify.ops import ACTIVATIONS
from pcbf_verify.ops.network import features_interval, mlp_interval
from pcbf_verify.systems import get_system

SETTINGS = settings(max_examples=15, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SYSTEMS = ("double_integrator", "inverted_pendulum", "dubins_car")
POINTS = 10
ROOT = Path(__file__).resolve().parents[2]


def _barrier(name: str, activation: str, hidden: tuple, weight_scale: float, seed: int) -> NeuralBarrier:
    torch.manual_seed(seed)
    barrier = NeuralBarrier(get_system(name), hidden=hidden, activation=activation, alpha=Alpha(1.5))
    with torch.no_grad():
        for layer in barrier.mlp.layers:
            layer.weight.mul_(weight_scale)
    return barrier


def _derivatives(barrier) -> ca.Function:
    """x -> Hessian of h_theta (n x n), of every c_v (stacked k n x n) and every c_v's third derivatives
    (k n^3, entry (a n + b) n + c), from CasADi's AD."""
    s, x, n = barrier.system, barrier.system.x, barrier.system.n
    ht = barrier.casadi_expression()
    g = ca.gradient(ht, x)
    cv = [ca.dot(g, s.f + ca.mtimes(s.g, ca.DM(v.reshape(-1, 1)))) + barrier.alpha.gamma * ht for v in s.inputs.vertices]
    third = [ca.jacobian(ca.hessian(c, x)[0][a, :].T, x)[b, e] for c in cv for a in range(n) for b in range(n)
             for e in range(n)]
    return ca.Function("d", [x], [ca.hessian(ht, x)[0], ca.vertcat(*[ca.hessian(c, x)[0] for c in cv]),
                                  ca.vertcat(*third)])


def _boxes(system, rng, count: int, log_width: float):
    width = (system.hi - system.lo) * 10.0**log_width * rng.uniform(0.5, 1.0, (count, system.n))
    centre = system.lo + (system.hi - system.lo) * rng.random((count, system.n))
    return centre - width / 2, centre + width / 2


def _inside(iv: Interval, value: np.ndarray, tol: float = 1e-9) -> bool:
    slack = tol * (1.0 + np.abs(value))
    return bool(np.all(iv.lo <= value + slack) and np.all(value - slack <= iv.hi))


@settings(SETTINGS, max_examples=9)
@given(
    name=st.sampled_from(SYSTEMS),
    activation=st.sampled_from(sorted(ACTIVATIONS)),
    hidden=st.sampled_from([(8,), (8, 8), (6, 6, 6)]),
    weight_scale=st.sampled_from([0.5, 1.0, 3.0]),
    log_width=st.floats(-3.0, 0.0),
    seed=st.integers(0, 10_000),
)
def test_third_order_enclosures_contain_casadi_derivatives(name, activation, hidden, weight_scale, log_width, seed):
    barrier = _barrier(name, activation, hidden, weight_scale, seed)
    rng = np.random.default_rng(seed)
    lo, hi = _boxes(barrier.system, rng, 4, log_width)
    box = barrier.raw_bounds(lo, hi, order=4)
    _, tight = hessian_enclosures(barrier, lo, hi, np.minimum(np.maximum(0.5 * (lo + hi), lo), hi), True)
    fn = _derivatives(barrier)
    n, k = barrier.system.n, barrier.system.inputs.vertices.shape[0]
    for b in range(len(lo)):
        pts = lo[b] + (hi[b] - lo[b]) * rng.random((POINTS, n))
        pts[0], pts[1] = lo[b], hi[b]
        for p in pts:
            hh, hc, tc = (np.array(v) for v in fn(p))
            for enclosures in (box, tight):
                assert _inside(enclosures["hess_h_theta"][b], hh)
                assert _inside(enclosures["hess_c_v"][b], hc.reshape(k, n, n))
            assert _inside(box["third_c_v"][b], tc.reshape(k, n, n, n))


@pytest.mark.parametrize("activation", sorted(ACTIVATIONS))
@pytest.mark.parametrize("order", [3, 4])
def test_activation_higher_derivatives_enclose_casadi(activation, order):
    act = ACTIVATIONS[activation]
    z = ca.SX.sym("z")
    d = act.casadi(z)
    for _ in range(order):
        d = ca.jacobian(d, z)
    derivative = ca.Function("d", [z], [d])
    rng = np.random.default_rng(order)
    lo = rng.uniform(-30, 30, 200)
    hi = lo + 10.0 ** rng.uniform(-6, 1.5, 200)
    enc = act.interval(Interval(lo, hi), order)[order]
    for i in range(len(lo)):
        for y in np.linspace(lo[i], hi[i], 7):
            v = float(derivative(y))
            assert enc.lo[i] - 1e-12 <= v <= enc.hi[i] + 1e-12, (activation, lo[i], hi[i], y, v)


def test_centred_network_enclosures_are_tighter_on_small_boxes():
    barrier = _barrier("inverted_pendulum", "tanh", (16, 16), 1.0, 3)
    rng = np.random.default_rng(3)
    lo, hi = _boxes(barrier.system, rng, 40, -2.0)
    form = barrier.network_form()
    plain = mlp_interval(features_interval(lo, hi, form.center, form.scale, form.periodic, 3), form.weights,
                         form.activation, 3)
    centred = barrier.network_bounds(lo, hi, 3)
    for a, b in zip(plain, centred):
        assert np.all(b.lo >= a.lo - 1e-12) and np.all(b.hi <= a.hi + 1e-12)
    assert np.median(centred[3].hi - centred[3].lo) <= np.median(plain[3].hi - plain[3].lo)
    assert np.median(centred[2].hi - centred[2].lo) < 0.5 * np.median(plain[2].hi - plain[2].lo)


@SETTINGS
@given(
    name=st.sampled_from(SYSTEMS),
    activation=st.sampled_from(sorted(ACTIVATIONS)),
    weight_scale=st.sampled_from([1.0, 3.0]),
    log_width=st.floats(-3.0, -0.5),
    level=st.sampled_from([0.0, -0.1]),
    fourth=st.booleans(),
    seed=st.integers(0, 10_000),
)
def test_quadratic_decisions_hold_on_sampled_points(name, activation, weight_scale, log_width, level, fourth, seed):
    barrier = _barrier(name, activation, (8, 8), weight_scale, seed)
    rng = np.random.default_rng(seed)
    lo, hi = _boxes(barrier.system, rng, 64, log_width)
    lo, hi = np.maximum(lo, barrier.system.lo), np.minimum(hi, barrier.system.hi)
    margin = 0.0
    proved, outside, bound, axis, children = decide_second_order(barrier, lo, hi, margin, level, fourth)
    assert not np.any(proved & outside)
    assert np.array_equal(children.index, np.flatnonzero(~(proved | outside)))
    assert np.all((axis == -1) | ~(proved | outside)) and np.all((axis >= -1) & (axis < barrier.system.n))
    n = barrier.system.n
    for b in range(len(lo)):
        pts = lo[b] + (hi[b] - lo[b]) * rng.random((400, n))
        ev = barrier.evaluate(pts)
        inside = ev["h_theta"] >= level
        if outside[b]:
            assert not inside.any()
        if proved[b] and inside.any():
            assert ev["c"][inside].min() > margin
            assert ev["c"][inside].min() >= bound[b] - 1e-9
    _check_pieces(barrier, children, margin, level, rng)


def _volume(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.prod(hi - lo, axis=-1)


def _check_pieces(barrier, children, margin: float, level: float, rng) -> None:
    """The decided pieces hold on sampled points (proved: c > margin where h_theta >= level; outside: h_theta < level)."""
    n = barrier.system.n
    for boxes, proved_piece in ((children.proved, True), (children.outside, False)):
        for j, (plo, phi) in enumerate(boxes[:200]):
            pts = plo + (phi - plo) * rng.random((50, n))
            ev = barrier.evaluate(pts)
            inside = ev["h_theta"] >= level
            if not proved_piece:
                assert not inside.any()
            elif inside.any():
                assert ev["c"][inside].min() > margin
                assert ev["c"][inside].min() >= children.proved_bound[j] - 1e-9


@pytest.mark.parametrize("name", ["double_integrator", "dubins_car"])
def test_undecided_boxes_are_tiled_by_their_pieces_and_shrunk_halves(name):
    # Per undecided box: the kept halves and the decided pieces tile it (volumes add up, every sampled
    # point of the box lies in one of them), the halves lie inside their side of the split axis' cut,
    # and the pieces hold on sampled points.
    barrier = _barrier(name, "tanh", (8, 8), 1.0, 3)
    rng = np.random.default_rng(3)
    lo, hi = _boxes(barrier.system, rng, 200, -1.5)
    lo, hi = np.maximum(lo, barrier.system.lo), np.minimum(hi, barrier.system.hi)
    proved, outside, _, axis, _ = decide_second_order(barrier, lo, hi, 0.0, 0.0)
    undecided = np.flatnonzero(~(proved | outside))[:12]
    assert len(undecided) >= 4
    shrunk = 0
    for b in undecided:
        _, _, _, ax, ch = decide_second_order(barrier, lo[b:b + 1], hi[b:b + 1], 0.0, 0.0)
        assert ch.index.tolist() == [0] and ax[0] == axis[b]
        kept = [(ch.lo[0, h], ch.hi[0, h]) for h in (0, 1) if ch.keep[0, h]]
        assert kept, "an undecided box has an undecided sub-box"
        parts = [*kept, *zip(ch.proved[:, 0], ch.proved[:, 1]), *zip(ch.outside[:, 0], ch.outside[:, 1])]
        total = sum(float(_volume(a, c)) for a, c in parts)
        assert total == pytest.approx(float(_volume(lo[b], hi[b])), rel=1e-9)
        for a, c in parts:
            assert np.all(a >= lo[b]) and np.all(c <= hi[b]) and np.all(a <= c)
        cut = 0.5 * (lo[b, ax[0]] + hi[b, ax[0]])
        if ch.keep[0, 0]:
            assert ch.hi[0, 0, ax[0]] <= cut + 1e-12 * abs(cut) + 1e-300
        if ch.keep[0, 1]:
            assert ch.lo[0, 1, ax[0]] >= cut - 1e-12 * abs(cut) - 1e-300
        pts = lo[b] + (hi[b] - lo[b]) * rng.random((500, barrier.system.n))
        covered = np.zeros(len(pts), dtype=bool)
        for a, c in parts:
            covered |= np.all((pts >= a) & (pts <= c), axis=1)
        assert covered.all()
        shrunk += sum(float(_volume(a, c)) for a, c in kept) < 0.999 * float(_volume(lo[b], hi[b]))
        _check_pieces(barrier, ch, 0.0, 0.0, rng)
    assert shrunk > 0  # not vacuous: the halves do shrink


def test_a_violating_box_is_never_proved():
    # h itself on the double integrator is not a barrier: where x2 > 0 near x = L no input keeps h >= 0.
    barrier = _barrier("double_integrator", "tanh", (8,), 1e-6, 0)  # h - (tiny)^2: h itself, a network form
    rng = np.random.default_rng(1)
    pts = barrier.system.lo + (barrier.system.hi - barrier.system.lo) * rng.random((20_000, 2))
    ev = barrier.evaluate(pts)
    bad = pts[(ev["h_theta"] >= 0) & (ev["c"] < 0)][:50]
    assert len(bad) > 10
    for half in (1e-4, 1e-2, 0.3):
        for fourth in (False, True):
            proved, _, _, _, children = decide_second_order(barrier, bad - half, bad + half, 0.0, 0.0, fourth)
            assert not proved.any()
            for plo, phi in children.proved:  # no decided piece holds a confirmed violation
                assert not np.any(np.all((bad >= plo) & (bad <= phi), axis=1))


def test_subdivisions_and_availability():
    assert [subdivisions(n) for n in (1, 2, 3, 4, 6, 7)] == [32, 32, 4, 2, 2, 0]
    assert available(_barrier("double_integrator", "tanh", (4,), 1.0, 0))
    assert not available(_barrier("quadrotor", "tanh", (4,), 1.0, 0))  # 12 states: 2^12 sub-boxes
    assert fourth_available(_barrier("dubins_car", "tanh", (4,), 1.0, 0))
    assert not fourth_available(_barrier("planar_quadrotor", "tanh", (4,), 1.0, 0))


def test_committed_model_proves_with_fewer_boxes():
    barrier = load_model(ROOT / "reports/double_integrator/model.pt").barrier
    with_form = prove(barrier)
    without = prove(barrier, second_order=False)
    assert with_form.status == without.status == "passed"
    assert with_form.figures["second_order_form"] and not without.figures["second_order_form"]
    assert with_form.figures["boxes_evaluated"] < 0.7 * without.figures["boxes_evaluated"]
    assert with_form.figures["c_lower_bound"] > 0


def test_the_form_decides_boxes_on_random_networks():
    # Not vacuous: on small boxes of random barriers the quadratic models prove and exclude a good share.
    counts = np.zeros(3)
    for name in SYSTEMS:
        barrier = _barrier(name, "tanh", (8, 8), 1.0, 1)
        rng = np.random.default_rng(1)
        lo, hi = _boxes(barrier.system, rng, 64, -2.0)
        proved, outside, _, _, _ = decide_second_order(barrier, lo, hi, 0.0, 0.0)
        counts += [proved.sum(), outside.sum(), len(lo)]
    assert counts[0] > 0.1 * counts[2] and counts[1] > 0.1 * counts[2]


@pytest.mark.parametrize("name", ["dubins_car", "examples.user_systems:triple_integrator", "planar_quadrotor"])
def test_network_third_derivatives_are_symmetric_and_enclose_autograd(name):
    """The network's third derivatives are enclosed once per sorted triple and copied to its permutations
    (ops.network._third): the enclosure is symmetric, and it holds torch's third derivatives at points of each box."""
    torch.manual_seed(5)
    barrier = NeuralBarrier(get_system(name), hidden=(8, 8), activation="tanh", alpha=Alpha(1.0))
    system, rng = barrier.system, np.random.default_rng(5)
    lo, hi = _boxes(system, rng, 12, -1.5)
    lo, hi = np.maximum(lo, system.lo), np.minimum(hi, system.hi)
    third = barrier.network_bounds(lo, hi, 3)[3]
    n = system.n
    for perm in ((0, 2, 1, 3), (0, 3, 2, 1), (0, 2, 3, 1)):
        assert np.array_equal(third.lo, third.lo.transpose(perm)) and np.array_equal(third.hi, third.hi.transpose(perm))

    def net(z):
        return barrier.network(z[None, :])[0]

    for b in range(len(lo)):
        for t in rng.uniform(0, 1, (3, n)):
            z = torch.tensor(lo[b] + t * (hi[b] - lo[b]), dtype=torch.float64)
            exact = torch.func.jacfwd(torch.func.hessian(net))(z).detach().numpy()
            assert exact.shape == (n, n, n)
            assert np.all(third.lo[b] <= exact + 1e-12) and np.all(exact <= third.hi[b] + 1e-12), (name, b)


@pytest.mark.parametrize("name,activation,hidden", [
    ("dubins_car", "tanh", (8, 8)),  # a periodic state: the features' own Hessian and third derivatives
    ("examples.user_systems:triple_integrator", "softplus", (6, 5, 4)),
    ("planar_quadrotor", "silu", (8, 8)),
    ("double_integrator", "tanh", (16,)),
])
def test_the_compact_symmetric_tensors_are_the_full_ones_bit_for_bit(name, activation, hidden):
    """Order 3 keeps H and T at their sorted indices through every layer (ops.network._compact): the enclosures,
    with and without the mean-value forms, are the full tensors' floats exactly, on small and wide boxes."""
    from pcbf_verify.ops.network import features_interval, mlp_interval

    barrier = _barrier(name, activation, hidden, 1.5, 3)
    form, system, rng = barrier.network_form(), barrier.system, np.random.default_rng(3)
    for log_width in (-2.5, -1.0, 0.0):
        lo, hi = _boxes(system, rng, 40, log_width)
        mid = (lo + hi) / 2
        feats = features_interval(lo, hi, form.center, form.scale, form.periodic, 3)
        centre = features_interval(mid, mid, form.center, form.scale, form.periodic, 3)
        dx = Interval(lo - mid, hi - mid)
        for args in ((), (centre, dx)):
            got = mlp_interval(feats, form.weights, form.activation, 3, *args, compact=True)
            want = mlp_interval(feats, form.weights, form.activation, 3, *args, compact=False)
            for a, b in zip(got, want):
                assert a.lo.shape == b.lo.shape
                assert np.array_equal(a.lo, b.lo) and np.array_equal(a.hi, b.hi), (name, log_width, len(args))
