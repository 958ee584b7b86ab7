"""Interval arithmetic: every enclosure against dense sampling, tightness of monotone ops, network bounds vs torch."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch

from certify.interval import barrier_bounds, network_bounds
from pcbf_verify import interval as iv
from pcbf_verify.barrier import AnalyticBarrier, NeuralBarrier
from pcbf_verify.bounds import fgh_bounds
from pcbf_verify.graph import BINARY_OPS, UNARY_OPS, Program, evaluate_numpy
from pcbf_verify.interval import Interval, IntervalBackend, program_bounds
from pcbf_verify.systems import get_system
from tests.helpers import periodic_pendulum

RNG_SEED = 1234
SAMPLES = 64


def _boxes(rng, centres, widths):
    """Return (lo, hi) boxes around centres with the given half-widths."""
    return centres - widths, centres + widths


def _samples(rng, lo, hi, count=SAMPLES):
    """Return (K, count) points in each box, both ends included."""
    t = rng.random((lo.size, count))
    t[:, 0], t[:, 1] = 0.0, 1.0
    # Clipped: lo + (hi - lo) t may round past hi, and such a point is not in the box.
    return np.clip(lo[:, None] + (hi - lo)[:, None] * t, lo[:, None], hi[:, None])


# domains per op: centres and half-widths of random boxes, chosen to hit the hard cases
def _unary_cases(rng, name):
    K = 400
    if name in ("sin", "cos", "tan"):
        # Boxes around k pi/2 cross the extrema (and tan's poles); the rest are generic.
        k = rng.integers(-8, 9, K // 2)
        c = np.concatenate([k * np.pi / 2 + rng.normal(0, 0.05, K // 2), rng.uniform(-20, 20, K // 2)])
        w = np.concatenate([rng.uniform(0, 0.3, K // 2), rng.uniform(0, 4.0, K // 2)])
        return c, w
    if name in ("exp", "expm1"):
        return rng.uniform(-700, 700, K) * rng.random(K) ** 3, rng.uniform(0, 3, K)
    if name == "tanh":
        return rng.uniform(-30, 30, K) * rng.random(K) ** 2, rng.uniform(0, 2, K)
    if name in ("sqrt", "log"):
        c = 10.0 ** rng.uniform(-8, 3, K)
        return c, c * rng.random(K)
    if name == "log1p":
        c = -1 + 10.0 ** rng.uniform(-8, 2, K)
        return c, (c + 1) * rng.random(K)
    if name == "inv":
        s = rng.choice([-1.0, 1.0], K)
        c = s * 10.0 ** rng.uniform(-4, 3, K)
        return c, np.abs(c) * 0.99 * rng.random(K)
    # neg, sq, twice, fabs, assign: boxes around 0 and elsewhere
    c = np.concatenate([rng.normal(0, 0.1, K // 2), rng.uniform(-100, 100, K // 2)])
    return c, rng.uniform(0, 2, K)


_NUMPY_UNARY = {
    "neg": np.negative,
    "sq": np.square,
    "twice": lambda a: 2 * a,
    "sqrt": np.sqrt,
    "sin": np.sin,
    "cos": np.cos,
    "tan": np.tan,
    "exp": np.exp,
    "log": np.log,
    "tanh": np.tanh,
    "fabs": np.abs,
    "inv": lambda a: 1 / a,
    "log1p": np.log1p,
    "expm1": np.expm1,
    "assign": lambda a: a,
}
_MONOTONE = {"neg", "twice", "sqrt", "exp", "log", "tanh", "inv", "log1p", "expm1", "assign"}


def test_every_graph_op_is_supported():
    """Every op name the graph walker emits has an interval version."""
    backend = IntervalBackend()
    a = Interval(np.array([0.5]), np.array([0.7]))
    for name in UNARY_OPS.values():
        backend.unary(name, a)
    for name in BINARY_OPS.values():
        backend.binary(name, a, a, 2.0 if name == "constpow" else None)


@pytest.mark.parametrize("name", sorted(set(UNARY_OPS.values())))
def test_unary_encloses_samples(name):
    """Every sampled value of the op over a box lies in its interval; monotone ops are tight."""
    rng = np.random.default_rng(RNG_SEED)
    c, w = _unary_cases(rng, name)
    lo, hi = _boxes(rng, c, w)
    out = IntervalBackend().unary(name, Interval(lo, hi))
    pts = _samples(rng, lo, hi)
    with np.errstate(all="ignore"):
        vals = _NUMPY_UNARY[name](pts)
    finite = np.isfinite(vals)
    inside = (out.lo[:, None] <= vals) & (vals <= out.hi[:, None])
    assert np.all(inside | ~finite), f"{name}: sampled value outside its interval"
    assert np.all(out.lo <= out.hi)
    if name in _MONOTONE:
        # Ends are sampled, so the sampled range is the exact range up to a few ulps.
        ok = np.all(finite, axis=1)
        rng_width = vals[ok].max(axis=1) - vals[ok].min(axis=1)
        width = out.hi[ok] - out.lo[ok]
        scale_ = np.maximum(np.abs(vals[ok]).max(axis=1), 1e-300)
        assert np.all(width <= rng_width * (1 + 1e-9) + 1e-12 * scale_ + 1e-290), name


def test_trig_extrema_are_exact():
    """sin/cos over boxes that contain an extremum reach exactly +-1 and are tight elsewhere."""
    s = iv.sin(
        Interval(np.array([np.pi / 2 - 0.1, -np.pi / 2 - 0.1, 0.1]), np.array([np.pi / 2 + 0.1, -np.pi / 2 + 0.2, 0.2]))
    )
    assert s.hi[0] == 1.0 and s.lo[1] == -1.0
    assert s.lo[0] == pytest.approx(np.sin(np.pi / 2 - 0.1), abs=1e-14)
    assert s.lo[2] == pytest.approx(np.sin(0.1), abs=1e-14) and s.hi[2] == pytest.approx(np.sin(0.2), abs=1e-14)
    c = iv.cos(
        Interval(np.array([-0.1, np.pi - 0.1, 2 * np.pi - 0.01]), np.array([0.2, np.pi + 0.05, 2 * np.pi + 0.01]))
    )
    assert c.hi[0] == 1.0 and c.lo[1] == -1.0 and c.hi[2] == 1.0
    assert c.lo[0] == pytest.approx(np.cos(0.2), abs=1e-14)
    wide = iv.sin(Interval(np.array([0.0]), np.array([7.0])))
    assert wide.lo[0] == -1.0 and wide.hi[0] == 1.0


def test_domain_errors_are_unbounded():
    """Division by an interval containing 0, sqrt/log of negatives and tan across a pole claim nothing."""
    a = Interval(np.array([1.0]), np.array([2.0]))
    z = Interval(np.array([-0.1]), np.array([0.1]))
    for out in (iv.div(a, z), iv.inv(z), iv.sqrt(z), iv.log(z), iv.tan(Interval(np.array([1.5]), np.array([1.6])))):
        assert out.lo[0] == -np.inf and out.hi[0] == np.inf
    assert iv.log1p(Interval(np.array([-1.5]), np.array([0.0]))).lo[0] == -np.inf
    # Through a graph: sin(sqrt(x)) on x < 0 is undefined, so sin's [-1, 1] must not hide it.
    x = ca.SX.sym("x")
    prog = Program(ca.Function("f", [x], [ca.sin(ca.sqrt(x)) + 0 * ca.exp(x)]))
    (out,) = program_bounds(prog, np.array([[-1.0], [1.0]]), np.array([[0.5], [2.0]]))
    assert out.lo[0, 0, 0] == -np.inf and out.hi[0, 0, 0] == np.inf
    assert np.isfinite(out.lo[1, 0, 0]) and out.lo[1, 0, 0] <= np.sin(1.0)


def test_multiplication_signs_and_zero_times_inf():
    """Products of intervals of every sign pattern enclose samples; 0 * inf is never a claim."""
    rng = np.random.default_rng(RNG_SEED)
    K = 2000
    al, bl = rng.normal(0, 2, K), rng.normal(0, 2, K)
    ah, bh = al + rng.exponential(1, K), bl + rng.exponential(1, K)
    A, B = Interval(al, ah), Interval(bl, bh)
    pa, pb = _samples(rng, al, ah), _samples(rng, bl, bh)
    for fn, ref in (
        (iv.mul, np.multiply),
        (iv.add, np.add),
        (iv.sub, np.subtract),
        (iv.fmin, np.minimum),
        (iv.fmax, np.maximum),
    ):
        out = fn(A, B)
        vals = ref(pa, pb)
        assert np.all((out.lo[:, None] <= vals) & (vals <= out.hi[:, None])), fn.__name__
    # Exact products of corners are attained: the interval is tight up to rounding.
    m = iv.mul(A, B)
    corners = np.stack([al * bl, al * bh, ah * bl, ah * bh])
    assert np.allclose(m.lo, corners.min(0), rtol=1e-15, atol=1e-300)
    inf = iv.mul(Interval(np.array([0.0]), np.array([1.0])), Interval(np.array([-np.inf]), np.array([np.inf])))
    assert inf.lo[0] == -np.inf and inf.hi[0] == np.inf


def _reference_mul(a: Interval, b: Interval) -> Interval:
    """The product as first written: four corner products, their min and max, rounded outward, then the fix-up."""
    with np.errstate(invalid="ignore", over="ignore"):
        p = [a.lo * b.lo, a.lo * b.hi, a.hi * b.lo, a.hi * b.hi]
        lo = np.minimum(np.minimum(p[0], p[1]), np.minimum(p[2], p[3]))
        hi = np.maximum(np.maximum(p[0], p[1]), np.maximum(p[2], p[3]))
        return Interval(iv.down(lo), iv.up(hi))


def test_multiplication_in_place_is_the_reference_product_bit_for_bit():
    """``mul`` computes in the corner products' own memory and fixes its sides in place (``Interval._own``): the same
    floats as the plain formula, on every sign, zero, infinity, NaN, overflow and subnormal, with broadcasting, 0-d
    operands and sides of different shapes falling back to it; the operands are never written."""
    rng = np.random.default_rng(RNG_SEED)
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e308, -1e308, 5e-324, -5e-324, 1.0, -1.0, 1e-300])

    def draw(shape):
        x = rng.standard_normal(shape) * 10.0 ** rng.integers(-300, 300, shape)
        mask = rng.random(shape) < 0.25
        x[mask] = rng.choice(special, int(mask.sum()))
        return x

    cases = []
    for shape in [(997,), (40, 7), (3, 4, 5)]:
        for _ in range(20):
            a0, a1, b0, b1 = (draw(shape) for _ in range(4))
            cases.append((Interval(np.minimum(a0, a1), np.maximum(a0, a1)), Interval(np.minimum(b0, b1), np.maximum(b0, b1))))
            cases.append((Interval(a0, a1), Interval(b0, b1)))  # inverted and NaN sides as well
    cases.append((Interval(rng.random((5, 1)), rng.random((5, 1)) + 1), Interval(rng.random((1, 4)), 2.0)))
    cases.append((Interval(2.0, 3.0), Interval(-1.0, 4.0)))
    cases.append((Interval(np.zeros(3), 1.0), Interval(np.ones(3), np.full(3, 2.0))))
    for a, b in cases:
        before = [x.copy() for x in (a.lo, a.hi, b.lo, b.hi)]
        got, want = iv.mul(a, b), _reference_mul(a, b)
        assert np.array_equal(np.broadcast_to(got.lo, want.shape), np.broadcast_to(want.lo, want.shape))
        assert np.array_equal(np.broadcast_to(got.hi, want.shape), np.broadcast_to(want.hi, want.shape))
        assert not np.isnan(got.lo).any() and not np.isnan(got.hi).any()
        for x, y in zip(before, (a.lo, a.hi, b.lo, b.hi)):
            assert np.array_equal(x, y, equal_nan=True)


def test_own_fixes_in_place_and_copies_what_it_may_not_write():
    lo, hi = np.array([np.nan, np.inf, 1.0]), np.array([np.nan, -np.inf, 2.0])
    out = Interval._own(lo, hi)
    assert out.lo is lo and out.hi is hi
    assert out.lo.tolist() == [-np.inf, -np.inf, 1.0] and out.hi.tolist() == [np.inf, np.inf, 2.0]
    frozen = np.array([np.nan, 1.0])
    frozen.flags.writeable = False
    shared = Interval._own(frozen, frozen)  # not writable, one array for both sides: the plain constructor
    assert shared.lo.tolist() == [-np.inf, 1.0] and shared.hi.tolist() == [np.inf, 1.0]
    assert np.isnan(frozen[0])


def test_rounding_is_outward():
    """0.1 + 0.2 has no exact float: the interval must strictly contain the rounded result."""
    s = iv.add(Interval(np.array([0.1])), Interval(np.array([0.2])))
    assert s.lo[0] < 0.1 + 0.2 < s.hi[0]
    from fractions import Fraction

    exact = Fraction(0.1) + Fraction(0.2)
    assert Fraction(float(s.lo[0])) <= exact <= Fraction(float(s.hi[0]))
    p = iv.mul(Interval(np.array([1 / 3])), Interval(np.array([3.0])))
    assert Fraction(float(p.lo[0])) <= Fraction(1 / 3) * 3 <= Fraction(float(p.hi[0]))


def _graph_cases():
    """SX expressions of one and two variables covering every op, with their domains."""
    x = ca.SX.sym("x", 2)
    a, b = x[0], x[1]
    return x, [
        ("div", a / b, (-3, 3), (0.5, 4)),
        ("div_neg", a / b, (-3, 3), (-4, -0.5)),
        ("constpow3", a**3, (-2, 2), (0, 1)),
        ("constpow2.5", a**2.5, (0, 3), (0, 1)),
        ("constpow-2", a ** (-2), (0.2, 3), (0, 1)),
        ("pow", a**b, (0.1, 3), (-2, 2)),
        ("fmin", ca.fmin(a, b), (-2, 2), (-2, 2)),
        ("fmax", ca.fmax(a, b), (-2, 2), (-2, 2)),
        ("mix", ca.sin(a) * ca.exp(-b * b) + ca.tanh(a * b) - ca.log1p(b * b) / (2 + ca.cos(a)), (-4, 4), (-3, 3)),
        ("sq_fabs", ca.fabs(a) * b**2 - ca.sqrt(1 + a * a), (-2, 2), (-2, 2)),
    ]


@pytest.mark.parametrize("case", range(len(_graph_cases()[1])))
def test_graph_walk_encloses_samples(case):
    """The interval walk of a CasADi graph encloses the float walk at sampled points of each box."""
    x, cases = _graph_cases()
    name, expr, (a0, a1), (b0, b1) = cases[case]
    prog = Program(ca.Function("f", [x], [expr]))
    rng = np.random.default_rng(case)
    K = 300
    c = np.stack([rng.uniform(a0, a1, K), rng.uniform(b0, b1, K)], axis=1)
    w = rng.uniform(0, 0.3, (K, 2)) * np.array([a1 - a0, b1 - b0])
    lo, hi = np.maximum(c - w, [a0, b0]), np.minimum(c + w, [a1, b1])
    (out,) = program_bounds(prog, lo, hi)
    pts = np.clip(lo[:, None, :] + (hi - lo)[:, None, :] * rng.random((K, 40, 2)), lo[:, None, :], hi[:, None, :])
    vals = evaluate_numpy(prog, pts.reshape(-1, 2))[0].reshape(K, 40)
    assert np.all((out.lo[:, 0, 0, None] <= vals) & (vals <= out.hi[:, 0, 0, None])), name


def test_system_bounds_enclose_f_g_h():
    """Interval bounds of f, g, h, grad h of a catalog system enclose its float evaluation."""
    system = get_system("inverted_pendulum")
    rng = np.random.default_rng(5)
    K = 200
    c = system.sample_box(rng, K)
    lo, hi = c - 0.1, c + 0.1
    b = fgh_bounds(system, lo, hi)
    pts = np.clip(lo[:, None, :] + 0.2 * rng.random((K, 30, 2)), lo[:, None, :], hi[:, None, :])
    ev = system.evaluate(pts.reshape(-1, 2))
    for key, arr in ev.items():
        arr = arr.reshape((K, 30) + arr.shape[1:])
        blo = np.expand_dims(b[key].lo, 1)
        bhi = np.expand_dims(b[key].hi, 1)
        assert np.all((blo <= arr) & (arr <= bhi)), key


# ---------------------------------------------------------------- the network in matrix form


def _three_states(periodic: bool = False):
    """A 3-state system (a, v, z) with a heading-like first state (2 pi periodic in it), for the n = 3 code paths."""
    from pcbf_verify.systems import ControlAffineSystem, InputPolytope

    x = ca.SX.sym("x", 3)
    return ControlAffineSystem(
        name="three",
        x=x,
        f=ca.vertcat(x[1], ca.sin(x[0]), -x[2]),
        g=ca.vertcat(0, 1, ca.sin(x[0])),
        h=1 - (2 * (1 - ca.cos(x[0])) + x[1] ** 2 + x[2] ** 2) / 4,
        periodic=(periodic, False, False),
        state_lo=(-np.pi, -2.0, -2.0),
        state_hi=(np.pi, 2.0, 2.0),
        inputs=InputPolytope.box([-1.0], [1.0]),
        state_names=("a", "v", "z"),
        input_names=("u",),
    )


def _random_barrier(system, activation, seed, scale_weights=1.5):
    torch.manual_seed(seed)
    barrier = NeuralBarrier(system, hidden=(16, 16), activation=activation)
    with torch.no_grad():
        for layer in barrier.mlp.layers:
            layer.weight.mul_(scale_weights)
            layer.bias.uniform_(-1, 1)
    return barrier


def _torch_value_jacobian_hessian(barrier, x):
    xt = torch.as_tensor(x, dtype=torch.float64)
    net = lambda z: barrier.network(z[None])[0]  # noqa: E731
    vals = barrier.network(xt).detach().numpy()
    jac = np.stack([torch.autograd.functional.jacobian(net, xi).numpy() for xi in xt])
    hess = np.stack([torch.autograd.functional.hessian(net, xi).numpy() for xi in xt[:60]])
    return vals, jac, hess


@pytest.mark.parametrize(
    "system_name, activation, periodic",
    [
        ("double_integrator", "tanh", False),
        ("double_integrator", "softplus", False),
        ("inverted_pendulum", "silu", False),
        ("periodic_pendulum", "tanh", True),
        ("periodic_pendulum", "softplus", True),
        ("periodic_pendulum", "silu", True),
        ("three_states", "tanh", True),
    ],
)
def test_network_bounds_enclose_torch(system_name, activation, periodic):
    """Value, Jacobian and Hessian bounds of the MLP enclose torch's values and autograd derivatives."""
    if system_name == "three_states":
        system = _three_states(periodic)
    else:
        system = periodic_pendulum() if periodic else get_system(system_name)
    barrier = _random_barrier(system, activation, seed=7)
    rng = np.random.default_rng(11)
    K = 60
    c = system.sample_box(rng, K)
    w = rng.uniform(0, 0.2, (K, system.n)) * (system.hi - system.lo)
    lo, hi = c - w, c + w
    N, J, H = network_bounds(barrier, lo, hi, order=2)
    for _rep in range(4):
        x = np.clip(lo + (hi - lo) * rng.random((K, system.n)), lo, hi)
        vals, jac, hess = _torch_value_jacobian_hessian(barrier, x)
        assert np.all((N.lo <= vals) & (vals <= N.hi))
        assert np.all((J.lo <= jac) & (jac <= J.hi))
        assert np.all((H.lo[:60] <= hess) & (hess <= H.hi[:60]))
    # Small boxes give narrow value bounds (the bound is not absurdly loose).
    mid = 0.5 * (lo + hi)
    N0, J0 = network_bounds(barrier, mid - 1e-6, mid + 1e-6, order=1)
    assert np.all(N0.hi - N0.lo < 1e-3 * (1 + np.abs(N0.hi)))


@pytest.mark.parametrize(
    "system_name, activation",
    [
        ("double_integrator", "tanh"),
        ("double_integrator", "softplus"),
        ("double_integrator", "silu"),
        ("three_states", "silu"),
        ("planar_quadrotor", "tanh"),  # 4 input vertices: 6 pair midpoints and the centroid join the vertices
    ],
)
def test_barrier_bounds_enclose_condition(system_name, activation):
    """h_theta, grad h_theta and every c_v bounds (natural and mean-value) enclose barrier.evaluate."""
    if system_name == "three_states":
        system = _three_states(periodic=True)
    else:
        system = get_system(system_name)
    n = system.n
    barrier = _random_barrier(system, activation, seed=3, scale_weights=1.0)
    rng = np.random.default_rng(2)
    K = 300
    c = system.sample_box(rng, K)
    w = 10.0 ** rng.uniform(-4, -0.5, (K, 1)) * np.ones((1, n))
    lo, hi = c - w, c + w
    for mv in (False, True):
        bb = barrier_bounds(barrier, lo, hi, mean_value=mv)
        for _rep in range(5):
            x = np.clip(lo + (hi - lo) * rng.random((K, n)), lo, hi)
            ev = barrier.evaluate(x)
            assert np.all(bb.h_theta.contains(ev["h_theta"]))
            assert np.all(bb.c_v.contains(ev["c_v"]))
            assert np.all(bb.c_lower <= ev["c"])
        # The in-set bound holds wherever h_theta >= level inside the box (level chosen so many boxes straddle it).
        level = float(np.median(barrier.h(c)))
        bl = barrier_bounds(barrier, lo, hi, mean_value=mv, level=level)
        assert np.all(bl.c_lower_in_set >= bl.c_lower)
        for _rep in range(5):
            x = np.clip(lo + (hi - lo) * rng.random((K, n)), lo, hi)
            ev = barrier.evaluate(x)
            in_set = ev["h_theta"] >= level
            assert np.all(bl.c_lower_in_set[in_set] <= ev["c"][in_set])
        mid_ev = barrier.evaluate(bb.mid)
        assert np.all(bb.mid_h_theta.contains(mid_ev["h_theta"]))
        assert np.all(bb.mid_c_v.contains(mid_ev["c_v"]))
    # On small boxes the mean-value form is tighter than the natural form.
    small = w[:, 0] < 1e-3
    nat = barrier_bounds(barrier, lo, hi, mean_value=False)
    mvf = barrier_bounds(barrier, lo, hi, mean_value=True)
    assert np.all(mvf.c_v.hi - mvf.c_v.lo <= nat.c_v.hi - nat.c_v.lo + 1e-12)
    assert np.median((mvf.c_v.hi - mvf.c_v.lo)[small] / (nat.c_v.hi - nat.c_v.lo)[small]) < 0.9


def test_analytic_barrier_bounds_enclose_condition():
    """The graph walk of an AnalyticBarrier encloses its float evaluation, periodic-looking terms included."""
    system = get_system("inverted_pendulum")
    x = system.x
    barrier = AnalyticBarrier(system, 0.5 - x[0] ** 2 - 0.3 * ca.sin(x[0]) * x[1] - x[1] ** 2 + 0.1 * ca.cos(3 * x[1]))
    rng = np.random.default_rng(9)
    K = 300
    c = system.sample_box(rng, K)
    w = 10.0 ** rng.uniform(-4, -0.5, (K, 1)) * np.ones((1, 2))
    bb = barrier_bounds(barrier, c - w, c + w)
    for _rep in range(5):
        pts = np.clip(c - w + 2 * w * rng.random((K, 2)), c - w, c + w)
        ev = barrier.evaluate(pts)
        assert np.all(bb.h_theta.contains(ev["h_theta"]))
        assert np.all(bb.c_v.contains(ev["c_v"]))


def test_inputs_between_the_vertices_give_sound_and_tighter_lower_bounds():
    """lb c from constant inputs between the vertices (certify.interval.with_inputs_between): never above the
    sampled c on a box, never below the vertices' own bound, and above it where the best vertex changes."""
    from certify.interval import between_weights

    for k in (2, 3, 4, 8, 16):
        W = between_weights(k)
        assert np.all(W >= 0) and np.all(W.sum(axis=1) == 1.0)  # exactly, in floats
    system = get_system("planar_quadrotor")
    x = system.x
    # Near hover (vz = omega = 0) every vertex of the thrust box moves c fast: no thrust or full thrust by
    # -+2 g per unit of vz, one rotor alone by -+2 (l / I) m g / 9 = 69 per unit of omega (the rotors' difference
    # turns the quadrotor at l / I = 65 rad/s^2 per newton).  The midpoint of (m g, 0) and (0, m g) is the hover
    # thrust: neither term, so c = gamma h_theta > 0 across boxes on which no vertex alone is positive.
    barrier = AnalyticBarrier(system, 1.0 - x[4] ** 2 - x[5] ** 2 / 9)
    rng = np.random.default_rng(7)
    K = 400
    c = system.sample_box(rng, K)
    c[:, 2] = rng.uniform(-0.05, 0.05, K)
    c[:, 4:] = rng.uniform(-0.05, 0.05, (K, 2))
    w = 10.0 ** rng.uniform(-3, -1.5, (K, 1)) * (system.hi - system.lo)
    lo, hi = c - w, c + w
    bb = barrier_bounds(barrier, lo, hi, mean_value=True)
    vertices_only = np.max(bb.c_v.lo, axis=1)  # each vertex's own mean-value and natural forms
    assert np.all(bb.c_lower >= vertices_only)
    assert np.mean(bb.c_lower > vertices_only + 1e-6) > 0.25
    assert np.sum((vertices_only <= 0) & (bb.c_lower > 0)) >= 10  # boxes only the midpoints decide
    for _rep in range(8):
        xs = np.clip(lo + (hi - lo) * rng.random((K, system.n)), lo, hi)
        assert np.all(bb.c_lower <= barrier.evaluate(xs)["c"])
    # And on a random network (where the midpoints seldom win), still never above the sampled c.
    network = _random_barrier(system, "tanh", seed=5, scale_weights=1.0)
    bn = barrier_bounds(network, lo, hi, mean_value=True, level=0.0)
    for _rep in range(8):
        xs = np.clip(lo + (hi - lo) * rng.random((K, system.n)), lo, hi)
        ev = network.evaluate(xs)
        assert np.all(bn.c_lower <= ev["c"])
        assert np.all(bn.c_lower_in_set[ev["h_theta"] >= 0] <= ev["c"][ev["h_theta"] >= 0])
