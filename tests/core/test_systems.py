"""The catalog systems against hand-computed values, closed forms and brute-force simulation."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from pcbf_verify.errors import InputError
from pcbf_verify.systems import (
    CATALOG,
    ControlAffineSystem,
    InputPolytope,
    box_constraints,
    get_system,
    soft_max,
    soft_min,
)
from tests.helpers import braking_stays_safe

ROOT = Path(__file__).resolve().parents[2]
PI3 = math.pi / 3


def soft_min_hand(terms: list[float], k: float = 20.0) -> float:
    """-log(sum exp(-k t)) / k, written out by hand."""
    return -math.log(sum(math.exp(-k * t) for t in terms)) / k


def box_terms_hand(x: list[float], lo: list[float], hi: list[float]) -> list[float]:
    """(x - lo)/r and (hi - x)/r per coordinate, r the half-width (DESIGN: normalized constraints)."""
    terms = []
    for xi, a, b in zip(x, lo, hi):
        r = (b - a) / 2
        terms += [(xi - a) / r, (b - xi) / r]
    return terms


# --- f, g, h at hand-made points --------------------------------------------


def test_double_integrator_hand_values():
    system = get_system("double_integrator")
    ev = system.evaluate(np.array([[1.0, 2.0], [-4.0, -0.5]]))
    np.testing.assert_allclose(ev["f"], [[2.0, 0.0], [-0.5, 0.0]], atol=1e-15)
    np.testing.assert_allclose(ev["g"][:, :, 0], [[0.0, 1.0], [0.0, 1.0]], atol=1e-15)
    # x = (1, 2): normalized faces (1+5)/5, (5-1)/5, (2+5)/5, (5-2)/5.
    h1 = -math.log(math.exp(-24) + math.exp(-16) + math.exp(-28) + math.exp(-12)) / 20
    h2 = soft_min_hand([0.2, 1.8, 0.9, 1.1])
    np.testing.assert_allclose(ev["h"], [h1, h2], rtol=1e-13)
    assert system.n == 2 and system.m == 1
    assert system.state_lo == (-6.0, -6.0) and system.state_hi == (6.0, 6.0)
    np.testing.assert_array_equal(np.sort(system.inputs.vertices.ravel()), [-1.0, 1.0])


def test_inverted_pendulum_hand_values():
    system = get_system("inverted_pendulum")
    x = [0.5, 0.3]
    ev = system.evaluate(np.array([x]))
    np.testing.assert_allclose(ev["f"][0], [0.3, math.sin(0.5)], rtol=1e-15)
    np.testing.assert_allclose(ev["g"][0, :, 0], [0.0, 1.0])
    terms = [(0.5 + PI3) / PI3, (PI3 - 0.5) / PI3, 0.3 + 1.0, 1.0 - 0.3]
    np.testing.assert_allclose(ev["h"][0], soft_min_hand(terms), rtol=1e-13)
    np.testing.assert_allclose(system.lo, [-math.pi, -1.0])
    np.testing.assert_allclose(system.hi, [math.pi, 1.0])


def test_pendulum_lqr_hand_values():
    system = get_system("pendulum_lqr")
    ev = system.evaluate(np.array([[0.1, -0.5]]))
    # m = l = 1, g = 9.81: theta'' = 9.81 sin(theta) + u.
    np.testing.assert_allclose(ev["f"][0], [-0.5, 9.81 * math.sin(0.1)], rtol=1e-15)
    np.testing.assert_allclose(ev["g"][0, :, 0], [0.0, 1.0])
    terms = [(0.1 + 0.3) / 0.3, (0.3 - 0.1) / 0.3, (-0.5 + 1.5) / 1.5, (1.5 + 0.5) / 1.5]
    np.testing.assert_allclose(ev["h"][0], soft_min_hand(terms), rtol=1e-13)
    np.testing.assert_array_equal(np.sort(system.inputs.vertices.ravel()), [-3.0, 3.0])
    # m = 2, l = 0.5: a = g/l = 19.62, b = 1/(m l^2) = 2.
    other = get_system("pendulum_lqr", {"mass": 2.0, "length": 0.5})
    ev = other.evaluate(np.array([[0.1, -0.5]]))
    np.testing.assert_allclose(ev["f"][0], [-0.5, 19.62 * math.sin(0.1)], rtol=1e-15)
    np.testing.assert_allclose(ev["g"][0, :, 0], [0.0, 2.0])


def rotation_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi), body to world."""
    cx, sx, cy, sy, cz, sz = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def test_quadrotor_structure_and_hand_values():
    system = get_system("quadrotor")
    assert (system.n, system.m, len(system.inputs.vertices)) == (12, 4, 16)
    assert system.inputs.is_box
    mass, inertia = 1.0, np.array([0.0082, 0.0082, 0.0149])
    phi, theta, psi = 0.1, 0.2, 0.3
    w = np.array([0.1, -0.2, 0.3])
    state = np.array([0.3, -0.4, 1.2, 1.0, 2.0, 3.0, phi, theta, psi, *w])
    ev = system.evaluate(state[None])
    f, g = ev["f"][0], ev["g"][0]
    np.testing.assert_allclose(f[0:3], [1.0, 2.0, 3.0], rtol=1e-15)
    np.testing.assert_allclose(f[3:6], [0.0, 0.0, -9.81], atol=1e-15)
    # Body rates from Euler rates (ZYX): w = E eta'; invert numerically instead of using the closed form.
    E = np.array(
        [
            [1, 0, -np.sin(theta)],
            [0, np.cos(phi), np.sin(phi) * np.cos(theta)],
            [0, -np.sin(phi), np.cos(phi) * np.cos(theta)],
        ]
    )
    np.testing.assert_allclose(f[6:9], np.linalg.solve(E, w), rtol=1e-12)
    # Euler's equations without torque: I w' = -w x (I w).
    np.testing.assert_allclose(f[9:12], -np.cross(w, inertia * w) / inertia, rtol=1e-12)
    expected_g = np.zeros((12, 4))
    expected_g[3:6, 0] = rotation_zyx(phi, theta, psi) @ np.array([0, 0, 1]) / mass
    expected_g[9, 1], expected_g[10, 2], expected_g[11, 3] = 1 / inertia
    np.testing.assert_allclose(g, expected_g, atol=1e-14)
    # h: soft-min of the obstacle's soft-max (length scale 0.5) and the flight box faces.
    obstacle = [(-1.5 - 0.3) / 0.5, (0.3 + 0.25) / 0.5, (-0.375 + 0.4) / 0.5, (-0.4 - 0.375) / 0.5]
    outside = (math.log(sum(math.exp(20 * t) for t in obstacle)) - math.log(4)) / 20
    lo = [-2.5, -1.0, 0.5, -2, -2, -2, -math.pi / 4, -math.pi / 4, -math.pi / 2, -2, -2, -2]
    hi = [1.0, 1.0, 2.5, 2, 2, 2, math.pi / 4, math.pi / 4, math.pi / 2, 2, 2, 2]
    expected_h = soft_min_hand([outside, *box_terms_hand(list(state), lo, hi)])
    np.testing.assert_allclose(ev["h"][0], expected_h, rtol=1e-12)
    # Heavier frame: the thrust column scales with 1/m, f does not change.
    heavy = get_system("quadrotor", {"mass": 2.0}).evaluate(state[None])
    np.testing.assert_allclose(heavy["g"][0][3:6, 0], expected_g[3:6, 0] / 2, rtol=1e-14)
    np.testing.assert_allclose(heavy["f"][0], f, rtol=1e-15)


def _chain(f_rows, h_of, n=4):
    """A 4-state system x' = f(x) + e_3 u with h from the states ``h_of``; f rows as functions of the symbol x."""
    x = ca.SX.sym("x", n)
    return ControlAffineSystem(
        name="chain", x=x, f=ca.vertcat(*[row(x) for row in f_rows]), g=ca.vertcat(0, 0, 0, 1),
        h=soft_min(box_constraints(x, [-1.0] * len(h_of), [1.0] * len(h_of), list(h_of)), 20.0),
        state_lo=(-2.0,) * n, state_hi=(2.0,) * n, inputs=InputPolytope.box([-1.0], [1.0]),
        state_names=tuple(f"x{i}" for i in range(n)), input_names=("u",))


def test_relevant_states_are_the_closure_of_h_under_the_dynamics():
    """h on x0; x0' = x1; x1' = x3; x2' = x0 (x2 is driven by x0 but drives nothing h sees); x3' = u."""
    system = _chain([lambda x: x[1], lambda x: x[3], lambda x: x[0], lambda x: 0], h_of=[0])
    assert system.relevant_states == (0, 1, 3)
    # g counts as well as f: x1' = x2 * u would make x2 relevant.
    x = ca.SX.sym("x", 3)
    through_g = ControlAffineSystem(
        name="through_g", x=x, f=ca.vertcat(x[1], 0, 0), g=ca.vertcat(0, x[2], 0), h=soft_min(
            box_constraints(x, [-1.0], [1.0], [0]), 20.0), state_lo=(-2.0,) * 3, state_hi=(2.0,) * 3,
        inputs=InputPolytope.box([-1.0], [1.0]), state_names=("a", "b", "c"), input_names=("u",))
    assert through_g.relevant_states == (0, 1, 2)
    assert get_system("dubins_car").relevant_states == (0, 1, 2)
    assert get_system("examples.user_systems:ring_road").relevant_states == (1, 2)
    for name in CATALOG:
        system = get_system(name)
        assert system.relevant_states == tuple(range(system.n)), name


def test_grad_h_matches_finite_differences():
    rng = np.random.default_rng(3)
    for name in CATALOG:
        system = get_system(name)
        x = system.sample_box(rng, 5, *system.safe_set_bounds())
        grad = system.evaluate(x)["grad_h"]
        step = 1e-6
        for i in range(system.n):
            e = np.zeros(system.n)
            e[i] = step
            fd = (system.h_values(x + e) - system.h_values(x - e)) / (2 * step)
            np.testing.assert_allclose(grad[:, i], fd, rtol=1e-5, atol=1e-6, err_msg=f"{name} d h / d x[{i}]")


# --- soft-min and soft-max --------------------------------------------------


@pytest.mark.parametrize("count", [1, 2, 5, 25])
def test_soft_min_below_min_and_soft_max_below_max(count):
    rng = np.random.default_rng(count)
    t = ca.SX.sym("t", count)
    terms = [t[i] for i in range(count)]
    for k in [0.1, 0.5, 1.0, 3.0, 10.0, 20.0, 50.0, 100.0]:
        fmin = ca.Function("smin", [t], [soft_min(terms, k)])
        fmax = ca.Function("smax", [t], [soft_max(terms, k)])
        values = rng.uniform(-5, 5, size=(count, 400))
        values[:, :50] = rng.uniform(-5, 5, size=(1, 50))  # ties: all terms equal
        smin = np.asarray(fmin.map(400)(values)).ravel()
        smax = np.asarray(fmax.map(400)(values)).ravel()
        true_min, true_max = values.min(axis=0), values.max(axis=0)
        # Only rounding: log of the sum carries an error of a few ulps of |k t| + log N, divided by k.
        eps = np.finfo(float).eps
        slack_min = 8 * eps * (np.abs(true_min) + (math.log(count) + 1) / k)
        slack_max = 8 * eps * (np.abs(true_max) + (math.log(count) + 1) / k)
        assert np.all(smin <= true_min + slack_min), f"soft-min above min for k={k}"
        assert np.all(smax <= true_max + slack_max), f"soft-max above max for k={k}"
        # ...and they are close: within log(N)/k of the true value.
        assert np.all(smin >= true_min - math.log(count) / k - 1e-12)
        assert np.all(smax >= true_max - math.log(count) / k - 1e-12)


@pytest.mark.parametrize("k", [0.0, -5.0, float("nan"), float("inf")])
def test_soft_min_refuses_bad_sharpness(k):
    t = ca.SX.sym("t", 2)
    with pytest.raises(ValueError, match="sharpness"):
        soft_min([t[0], t[1]], k)
    with pytest.raises(ValueError, match="sharpness"):
        soft_max([t[0], t[1]], k)


# --- {h >= 0} inside S, h < 0 on the faces of X -----------------------------


def dense_points(system, rng: np.random.Generator, count: int) -> np.ndarray:
    """Points in X: a grid in 2-D, uniform samples plus samples near S's edge in higher dimension."""
    if system.n == 2:
        axes = [np.linspace(a, b, 401) for a, b in zip(system.lo, system.hi)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    lo, hi = system.safe_set_bounds()
    inside = system.sample_box(rng, count, lo, hi)
    return np.vstack([system.sample_box(rng, count), inside])


@pytest.mark.parametrize("name", sorted(CATALOG))
def test_superlevel_set_inside_true_safe_set(name):
    system = get_system(name)
    rng = np.random.default_rng(7)
    x = dense_points(system, rng, 100_000)
    h = system.h_values(x)
    inside = h >= 0
    assert inside.sum() > 100, "the test needs points with h >= 0"
    assert np.all(system.in_true_safe_set(x[inside])), f"{name}: a point with h >= 0 outside S"
    lo, hi = system.safe_set_bounds()
    assert np.all((x[inside] >= lo) & (x[inside] <= hi)), f"{name}: safe_set_bounds does not contain {{h >= 0}}"


@pytest.mark.parametrize("name", sorted(CATALOG))
def test_h_negative_on_faces_of_X(name):
    system = get_system(name)
    rng = np.random.default_rng(11)
    for i in range(system.n):
        if system.periodic[i]:
            continue
        for value in (system.lo[i], system.hi[i]):
            x = system.sample_box(rng, 2000)
            x[:, i] = value
            assert np.all(system.h_values(x) < 0), f"{name}: h >= 0 on the face x[{i}] = {value}"


def test_quadrotor_obstacle_is_excluded():
    system = get_system("quadrotor")
    rng = np.random.default_rng(5)
    lo, hi = system.safe_set_bounds()
    x = system.sample_box(rng, 20_000, lo, hi)
    # Put every point inside the inflated obstacle -1.5 < x < -0.25, |y| < 0.375.
    x[:, 0] = rng.uniform(-1.5, -0.25, len(x))
    x[:, 1] = rng.uniform(-0.375, 0.375, len(x))
    assert np.all(system.h_values(x) < 0)
    assert not np.any(system.in_true_safe_set(x))


# --- input polytopes ---------------------------------------------------------


def same_rows(a: np.ndarray, b: np.ndarray) -> bool:
    """True when a and b hold the same set of rows (any order)."""
    if a.shape != b.shape:
        return False
    return all(np.any(np.all(np.isclose(b, row, atol=1e-9), axis=1)) for row in a)


def test_from_halfspaces_box():
    A = np.vstack([np.eye(3), -np.eye(3)])
    b = np.array([1.0, 2.0, 3.0, 1.0, 0.0, 0.5])  # -1 <= u1 <= 1, 0 <= u2 <= 2, -0.5 <= u3 <= 3
    poly = InputPolytope.from_halfspaces(A, b)
    expected = np.array([[a, c, d] for a in (-1, 1) for c in (0, 2) for d in (-0.5, 3)], dtype=float)
    assert same_rows(poly.vertices, expected)
    assert same_rows(InputPolytope.box([-1, 0, -0.5], [1, 2, 3]).vertices, expected)


def test_from_halfspaces_triangle():
    A = np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]])
    b = np.array([0.0, 0.0, 2.0])
    poly = InputPolytope.from_halfspaces(A, b)
    assert same_rows(poly.vertices, np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]]))
    assert not poly.is_box
    assert poly.contains(np.array([[0.5, 0.5]]))[0] and not poly.contains(np.array([[1.5, 1.0]]))[0]


def test_from_halfspaces_hexagon():
    # The regular hexagon of circumradius 1: its six edge normals at 30 + 60 k degrees, offset cos 30.
    angles = np.deg2rad(30 + 60 * np.arange(6))
    A = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    b = np.full(6, math.cos(math.pi / 6))
    poly = InputPolytope.from_halfspaces(A, b)
    corners = np.deg2rad(60 * np.arange(6))
    assert same_rows(poly.vertices, np.stack([np.cos(corners), np.sin(corners)], axis=1))


def test_from_halfspaces_redundant_constraint_and_degenerate_vertex():
    # Square with a redundant cut through the corner (1, 1): still 4 vertices, no duplicates.
    A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0], [1.0, 1.0]])
    b = np.array([1.0, 1.0, 1.0, 1.0, 2.0, 5.0])
    poly = InputPolytope.from_halfspaces(A, b)
    assert same_rows(poly.vertices, np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float))


@pytest.mark.parametrize(
    "A, b",
    [
        # a half-plane strip cut by one diagonal: three vertices, but unbounded along +u1
        ([[-1.0, 0.0], [0.0, -1.0], [0.0, 1.0], [-1.0, -1.0]], [0.0, 0.0, 1.0, -0.5]),
        # empty: u1 <= 0 and u1 >= 1
        ([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], [0.0, -1.0, 1.0, 1.0]),
        # a single half-plane
        ([[1.0, 1.0]], [1.0]),
    ],
)
def test_from_halfspaces_refuses_unbounded_or_empty(A, b):
    with pytest.raises(ValueError, match="unbounded|empty"):
        InputPolytope.from_halfspaces(A, b)


def test_box_closed_form_equals_vertex_enumeration():
    rng = np.random.default_rng(0)
    for m in (1, 2, 3, 4):
        lo = rng.uniform(-3, 0, m)
        hi = lo + rng.uniform(0.1, 4, m)
        poly = InputPolytope.box(lo, hi)
        assert len(poly.vertices) == 2**m
        a = rng.normal(size=(500, m))
        a[:20, 0] = 0.0  # zero components: any vertex attains the max
        closed = a @ ((lo + hi) / 2) + np.abs(a) @ ((hi - lo) / 2)
        enumerated = np.max(a @ poly.vertices.T, axis=1)
        np.testing.assert_allclose(closed, enumerated, rtol=1e-13, atol=1e-13)
        value, vertex = poly.max_linear(a)
        np.testing.assert_allclose(value, closed, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(np.einsum("ij,ij->i", a, vertex), closed, rtol=1e-13, atol=1e-13)


# --- analytic viability kernels ----------------------------------------------


def grid_area(indicator, lo, hi, points: int = 2000) -> float:
    """Area of {indicator} by the midpoint rule on a points x points grid."""
    edges = [np.linspace(a, b, points + 1) for a, b in zip(lo, hi)]
    mids = [(e[1:] + e[:-1]) / 2 for e in edges]
    grid = np.stack(np.meshgrid(*mids, indexing="ij"), axis=-1).reshape(-1, 2)
    cell = np.prod([(b - a) / points for a, b in zip(lo, hi)])
    return float(indicator(grid).sum() * cell)


def test_double_integrator_kernel_area():
    system = get_system("double_integrator")
    assert system.kernel_area == pytest.approx(59.63, abs=0.01)
    assert grid_area(system.in_kernel, (-5, -5), (5, 5)) == pytest.approx(system.kernel_area, abs=0.05)


def test_inverted_pendulum_kernel_area():
    system = get_system("inverted_pendulum")
    assert system.kernel_area == pytest.approx(3.270, abs=0.005)
    assert grid_area(system.in_kernel, (-PI3, -1), (PI3, 1)) == pytest.approx(system.kernel_area, abs=0.01)
    # The kernel lies in S, whose area is 2 pi/3 * 2.
    assert system.kernel_area < 4 * PI3


def test_pendulum_lqr_kernel_area_matches_grid():
    system = get_system("pendulum_lqr")
    assert system.kernel_area is not None
    assert grid_area(system.in_kernel, (-0.3, -1.5), (0.3, 1.5)) == pytest.approx(system.kernel_area, rel=0.005)


@pytest.mark.parametrize("name, u_max", [("double_integrator", 1.0), ("inverted_pendulum", 1.0), ("pendulum_lqr", 3.0)])
def test_kernel_indicator_agrees_with_braking_simulation(name, u_max):
    system = get_system(name)
    lo, hi = system.safe_set_bounds()
    axes = [np.linspace(a, b, 31) for a, b in zip(lo, hi)]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    x = np.vstack([x, system.sample_box(np.random.default_rng(1), 300, lo - 0.1, hi + 0.1)])
    claimed = system.in_kernel(x)
    # Away from the boundary: the indicator is the same at all nearby points.
    step = 0.01 * (hi - lo)
    near = np.zeros(len(x), dtype=bool)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            near |= system.in_kernel(x + np.array([dx, dy]) * step) != claimed
    x, claimed = x[~near], claimed[~near]
    assert claimed.sum() > 50 and (~claimed).sum() > 50
    simulated = braking_stays_safe(system, x, u_max)
    mismatch = np.flatnonzero(simulated != claimed)
    assert mismatch.size == 0, f"{name}: kernel indicator disagrees with simulation at {x[mismatch[:5]]}"


def test_no_kernel_where_unknown():
    system = get_system("quadrotor")
    assert system.kernel is None and system.kernel_area is None
    assert system.in_kernel(np.zeros((3, 12))) is None


# --- fingerprint, graph walker ----------------------------------------------


def test_fingerprint_stable_and_sensitive():
    for name in CATALOG:
        assert get_system(name).fingerprint == get_system(name).fingerprint
    base = get_system("double_integrator").fingerprint
    assert get_system("double_integrator", {"sharpness": 20.0}).fingerprint == base
    assert get_system("double_integrator", {"sharpness": 21.0}).fingerprint != base
    pendulum = get_system("pendulum_lqr").fingerprint
    assert get_system("pendulum_lqr", {"u_max": 2.9}).fingerprint != pendulum
    assert get_system("pendulum_lqr", {"mass": 1.1}).fingerprint != pendulum
    assert get_system("quadrotor", {"mass": 1.2}).fingerprint != get_system("quadrotor").fingerprint
    assert len({get_system(name).fingerprint for name in CATALOG}) == len(CATALOG)


def test_fingerprint_stable_across_processes():
    code = "from pcbf_verify.systems import get_system; print(get_system('inverted_pendulum').fingerprint)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == get_system("inverted_pendulum").fingerprint


@pytest.mark.parametrize("name", sorted(CATALOG))
def test_graph_walker_equals_casadi(name):
    system = get_system(name)
    rng = np.random.default_rng(2)
    x = system.sample_box(rng, 50)
    ev = system.evaluate(x)
    f, g, h, gh = system.function.map(len(x))(x.T)
    np.testing.assert_allclose(ev["f"], np.asarray(f).T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ev["g"], np.asarray(g).reshape(system.n, len(x), system.m).transpose(1, 0, 2),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ev["h"], np.asarray(h).ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ev["grad_h"], np.asarray(gh).T, rtol=1e-12, atol=1e-12)
    # Point by point, without map, for the first few.
    for k in range(3):
        out = system.function(x[k])
        np.testing.assert_allclose(ev["g"][k], np.asarray(out[1]), rtol=1e-12, atol=1e-12)


def test_dynamics_is_f_plus_g_u():
    system = get_system("quadrotor")
    rng = np.random.default_rng(4)
    x = system.sample_box(rng, 10)
    u = rng.uniform(system.inputs.lo, system.inputs.hi, (10, 4))
    ev = system.evaluate(x)
    expected = ev["f"] + np.stack([ev["g"][k] @ u[k] for k in range(10)])
    np.testing.assert_allclose(system.dynamics(x, u), expected, rtol=1e-14)


# --- get_system errors ---------------------------------------------------------


@pytest.mark.parametrize(
    "reference, params, pattern",
    [
        ("no_such_system", None, "unknown system 'no_such_system'.*catalog"),
        ("", None, "non-empty"),
        ("no_such_module_xyz:build", None, "cannot import module 'no_such_module_xyz'"),
        ("examples.user_systems:no_such_function", None, "has no function 'no_such_function'"),
        ("examples.user_systems:", None, "package.module:function"),
        (":damped_cart", None, "package.module:function"),
        ("examples.user_systems:damped-cart", None, "package.module:function"),
        ("builtins:dict", None, "returned dict, not a ControlAffineSystem"),
        ("math:pi", None, "has no function 'pi'"),  # a constant is not callable
        ("double_integrator", {"no_such_param": 1.0}, "bad parameters.*no_such_param"),
        ("double_integrator", {"sharpness": "sharp"}, "failed to build"),
        ("double_integrator", {"sharpness": -1.0}, "sharpness must be a finite number > 0"),
        ("pendulum_lqr", {"theta_max": -0.3}, "lo < hi"),
        ("quadrotor", {"mass": 0.0}, "failed to build"),
        ("double_integrator", [1.0], "parameters must be a dict"),
    ],
)
def test_get_system_errors(reference, params, pattern):
    with pytest.raises(InputError, match=pattern) as info:
        get_system(reference, params)
    assert "\n" not in str(info.value)


def test_get_system_non_string_reference():
    with pytest.raises(InputError, match="non-empty string"):
        get_system(None)  # type: ignore[arg-type]


def test_get_system_records_reference():
    assert get_system("double_integrator").reference == "double_integrator"
    assert get_system("examples.user_systems:damped_cart").reference == "examples.user_systems:damped_cart"


def test_graph_walker_sparse_outputs_and_all_ops():
    from pcbf_verify.graph import Program, evaluate_numpy

    x = ca.SX.sym("x", 3)
    a, b, c = x[0], x[1], x[2]
    every_op = ca.vertcat(
        -a, a**2, 2 * a, ca.sqrt(ca.fabs(b) + 1), ca.sin(a), ca.cos(b), ca.tan(0.3 * c), ca.exp(0.5 * a),
        ca.log(b**2 + 1), ca.tanh(c), 1 / (c**2 + 2), ca.log1p(b**2), ca.expm1(0.2 * a), a + b, a - c,
        a * b, a / (c**2 + 1), ca.fmin(a, b), ca.fmax(b, c), a**3, ca.power(b**2 + 1, c),
    )
    fn = ca.Function(
        "mixed", [x], [every_op, ca.diag(x), ca.jacobian(a**2 * c, x), ca.SX(2, 2), ca.vertcat(0, b, 0)]
    )
    pts = np.random.default_rng(6).uniform(-2, 2, (40, 3))
    got = evaluate_numpy(Program(fn), pts)
    for k in range(len(pts)):
        for out, value in zip(fn(pts[k]), got):
            np.testing.assert_allclose(value[k], np.asarray(ca.densify(out)), rtol=1e-13, atol=1e-14)


def test_system_validation_refuses_unsound_boxes():
    import dataclasses

    from tests.helpers import periodic_pendulum

    base = get_system("inverted_pendulum")
    periodic = periodic_pendulum()  # one full turn, and f, g, h periodic in theta: fine
    assert dataclasses.replace(periodic, state_names=("a", "b")).periodic == (True, False)
    # A periodic state whose box is not one turn would let C leave X unchecked through its faces.
    with pytest.raises(ValueError, match="width 2 pi"):
        dataclasses.replace(get_system("double_integrator"), periodic=(True, False))
    with pytest.raises(ValueError, match="finite lo < hi"):
        dataclasses.replace(base, state_lo=(float("nan"), -1.0))
    with pytest.raises(ValueError, match="finite lo < hi"):
        dataclasses.replace(base, state_hi=(math.pi, float("inf")))
    for lo, hi in [([0.0], [0.0]), ([float("nan")], [1.0]), ([-float("inf")], [1.0]), ([0.0, 0.0], [1.0])]:
        with pytest.raises(ValueError, match="input box"):
            InputPolytope.box(lo, hi)
