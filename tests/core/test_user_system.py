"""The worked user system of docs/systems.md: loaded by reference, saved, trusted only when named."""

from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from pcbf_verify.barrier import NeuralBarrier
from pcbf_verify.checkpoint import load_model, save_model
from pcbf_verify.errors import InputError
from pcbf_verify.systems import get_system
from tests.helpers import braking_stays_safe

REF = "examples.user_systems:damped_cart"


def test_loads_by_reference_with_hand_values():
    system = get_system(REF)
    assert system.reference == REF and system.name == "damped_cart"
    assert (system.n, system.m) == (2, 1)
    ev = system.evaluate(np.array([[0.5, -1.0], [1.0, 0.4]]))
    # p' = v, v' = -0.5 v (+ u through g = (0, 1)).
    np.testing.assert_allclose(ev["f"], [[-1.0, 0.5], [0.4, -0.2]], rtol=1e-15)
    np.testing.assert_allclose(ev["g"][:, :, 0], [[0.0, 1.0], [0.0, 1.0]])
    terms = [(0.5 + 2) / 2, (2 - 0.5) / 2, (-1.0 + 1.5) / 1.5, (1.5 + 1.0) / 1.5]
    expected = -math.log(sum(math.exp(-20 * t) for t in terms)) / 20
    np.testing.assert_allclose(ev["h"][0], expected, rtol=1e-13)
    heavy = get_system(REF, {"friction": 2.0}).evaluate(np.array([[0.5, -1.0]]))
    np.testing.assert_allclose(heavy["f"][0], [-1.0, 2.0])


def test_checklist_safe_set_and_faces():
    system = get_system(REF)
    axes = [np.linspace(a, b, 301) for a, b in zip(system.lo, system.hi)]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    inside = system.h_values(x) >= 0
    assert inside.sum() > 1000 and np.all(system.in_true_safe_set(x[inside]))
    rng = np.random.default_rng(0)
    for i in range(2):
        for value in (system.lo[i], system.hi[i]):
            face = system.sample_box(rng, 500)
            face[:, i] = value
            assert np.all(system.h_values(face) < 0)


@pytest.mark.parametrize("friction", [0.0, 0.5, 2.0])
def test_cart_kernel_agrees_with_braking_simulation(friction):
    system = get_system(REF, {"friction": friction})
    lo, hi = system.safe_set_bounds()
    axes = [np.linspace(a, b, 25) for a, b in zip(lo, hi)]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    claimed = system.in_kernel(x)
    step = 0.01 * (hi - lo)
    near = np.zeros(len(x), dtype=bool)
    for d in ([1, 0], [-1, 0], [0, 1], [0, -1]):
        near |= system.in_kernel(x + np.array(d) * step) != claimed
    x, claimed = x[~near], claimed[~near]
    assert claimed.sum() > 50 and (~claimed).sum() > 20
    np.testing.assert_array_equal(braking_stays_safe(system, x, 1.0), claimed)


def test_cart_kernel_area_matches_grid():
    system = get_system(REF)
    n = 1500
    p = np.linspace(-2, 2, n + 1)
    v = np.linspace(-1.5, 1.5, n + 1)
    mids = np.stack(np.meshgrid((p[1:] + p[:-1]) / 2, (v[1:] + v[:-1]) / 2, indexing="ij"), axis=-1).reshape(-1, 2)
    grid = system.in_kernel(mids).sum() * (4 / n) * (3 / n)
    assert grid == pytest.approx(system.kernel_area, rel=2e-3)
    assert 0 < system.kernel_area < 12.0  # inside S, smaller than it


def test_hexagon_input_polytope_variant():
    system = get_system("examples.user_systems:damped_cart_polytope")
    assert system.m == 2 and len(system.inputs.vertices) == 6 and not system.inputs.is_box
    assert np.all(system.inputs.contains(system.inputs.vertices))


def make_model(tmp_path: Path, params: dict | None = None) -> tuple[Path, NeuralBarrier]:
    system = get_system(REF, params)
    torch.manual_seed(0)
    barrier = NeuralBarrier(system, hidden=(8, 8))
    path = tmp_path / "cart.pt"
    save_model(path, barrier, {"seed": 0}, {"l_vol": [0.1]})
    return path, barrier


def test_save_and_load_back_when_trusted(tmp_path):
    path, barrier = make_model(tmp_path, {"friction": 0.3})
    loaded = load_model(path, system=REF)
    assert loaded.system.reference == REF and loaded.system.params["friction"] == 0.3
    x = barrier.system.sample_box(np.random.default_rng(1), 200)
    np.testing.assert_array_equal(loaded.h(x), barrier.h(x))
    np.testing.assert_array_equal(loaded.condition(x), barrier.condition(x))
    # A system object is trusted too, if it is the same system.
    assert load_model(path, system=get_system(REF, {"friction": 0.3})).system.fingerprint == barrier.system.fingerprint


def test_loader_refuses_to_import_without_trust(tmp_path, monkeypatch):
    path, _ = make_model(tmp_path)
    for name in [m for m in sys.modules if m == "examples.user_systems"]:
        monkeypatch.delitem(sys.modules, name)
    with pytest.raises(InputError) as info:
        load_model(path)
    message = str(info.value)
    assert "\n" not in message and f"pass --system {REF}" in message
    assert "examples.user_systems" not in sys.modules, "the loader imported the user module without trust"


def test_trusted_but_changed_system_is_refused(tmp_path):
    path, _ = make_model(tmp_path)
    payload = torch.load(path, weights_only=True)
    payload["system"]["params"]["friction"] = 0.9
    torch.save(payload, path)
    with pytest.raises(InputError, match="fingerprint mismatch"):
        load_model(path, system=REF)


BROKEN_MODULE = textwrap.dedent(
    """
    import casadi as ca
    from examples.user_systems import damped_cart
    import dataclasses

    def with_atan2():
        s = damped_cart()
        return dataclasses.replace(s, f=ca.vertcat(ca.atan2(s.x[1], s.x[0]), 0))

    def with_free_symbol():
        s = damped_cart()
        y = ca.SX.sym("y")
        return dataclasses.replace(s, f=ca.vertcat(y, 0))

    def with_bad_shape():
        s = damped_cart()
        return dataclasses.replace(s, g=ca.vertcat(0, 1, 2))

    def returns_none():
        return None

    def raises():
        raise RuntimeError("line one\\nline two")
    """
)


@pytest.mark.parametrize(
    "function, pattern",
    [
        ("with_atan2", "operation 'atan2' is not supported"),
        ("with_free_symbol", "are free"),
        ("with_bad_shape", "g must be 2x1"),
        ("returns_none", "returned NoneType"),
        ("raises", "failed to build: line one line two"),
    ],
)
def test_mistakes_in_a_user_system_are_one_line(tmp_path, monkeypatch, function, pattern):
    (tmp_path / "my_broken_systems.py").write_text(BROKEN_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(InputError, match=pattern) as info:
        get_system(f"my_broken_systems:{function}")
    assert "\n" not in str(info.value)


def test_bad_parameters_of_user_system():
    with pytest.raises(InputError, match="failed to build: damped_cart needs"):
        get_system(REF, {"u_max": -1.0})
    with pytest.raises(InputError, match="bad parameters.*mass"):
        get_system(REF, {"mass": 1.0})


@pytest.mark.parametrize("name", ["my-car 2", "2nd car", "Wagen (ÄÖ)", "__x__y", "---"])
def test_any_system_name_builds_its_casadi_functions(name):
    """A user's system may be called anything printable; CasADi's function names are made from it, not the name."""
    import casadi as ca

    from certify.grid import FastEvaluator
    from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope, casadi_name

    x = ca.SX.sym("x", 2)
    system = ControlAffineSystem(name=name, x=x, f=ca.vertcat(x[1], 0), g=ca.vertcat(0, 1), h=1 - x[0] ** 2,
                                 state_lo=(-2, -3), state_hi=(2, 3), inputs=InputPolytope.box([-1], [1]),
                                 state_names=("p", "v"), input_names=("u",))
    reference = ControlAffineSystem(name="plain", x=x, f=system.f, g=system.g, h=system.h, state_lo=system.state_lo,
                                    state_hi=system.state_hi, inputs=system.inputs, state_names=("p", "v"),
                                    input_names=("u",))
    assert system.fingerprint == reference.fingerprint  # the name is not part of the algorithm
    np.testing.assert_allclose(system.evaluate(np.array([[0.5, 1.0]]))["h"], [0.75])
    ev = FastEvaluator(NeuralBarrier(system, hidden=(4,))).evaluate(np.array([[0.1, 0.2]]), keep=("h_theta",))
    assert np.isfinite(ev["c"]).all()
    assert casadi_name("double_integrator", "fgh") == "double_integrator_fgh"  # valid names stay as they are



def _drift_by_hand(name: str, x: np.ndarray) -> list[float]:
    if name == "triple_integrator":  # p' = v, v' = a, a' = u
        return [x[1], x[2], 0.0]
    if name in ("walled_arena", "round_arena"):  # the Dubins car at speed 1
        return [np.cos(x[2]), np.sin(x[2]), 0.0]
    return [x[1], -x[0] + (1 - x[0] ** 2) * x[1]]  # Van der Pol, mu = 1


@pytest.mark.parametrize("ref, point", [
    ("examples.user_systems:triple_integrator", [0.999, 0.5, 0.0]),  # at the wall p = 1, moving out
    ("examples.user_systems:van_der_pol", [1.499, 0.5]),  # at the face x1 = 1.5, moving out
    ("examples.user_systems:walled_arena", [3.999, 2.0, 0.0]),  # at the east wall, heading east
    ("examples.user_systems:round_arena", [1.999, 0.0, 0.0]),  # at the round wall, heading out
])
def test_the_3d_and_nonlinear_examples_have_their_dynamics_and_a_safe_set_that_is_not_invariant(ref, point):
    """The examples of docs/training.md ("Systems the catalog does not have"): S itself violates the condition at a
    point of S (no input turns the motion in time), so a barrier must carve it; h < 0 at X's corners."""
    system = get_system(ref)
    x = np.array([point])
    ev = system.evaluate(x)
    np.testing.assert_allclose(ev["f"][0], _drift_by_hand(system.name, x[0]), rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(ev["g"][0][:, 0], [0.0] * (system.n - 1) + [1.0])
    eps = 1e-6
    grad = np.array([(system.evaluate(x + eps * e)["h"][0] - system.evaluate(x - eps * e)["h"][0]) / (2 * eps)
                     for e in np.eye(system.n)])
    assert ev["h"][0] >= 0
    best = max(grad @ (ev["f"][0] + ev["g"][0] @ v) for v in system.inputs.vertices) + ev["h"][0]
    assert best < -0.1  # max over U of dh/dt + h < 0: S is not invariant here
    corners = np.array(np.meshgrid(*zip(system.lo, system.hi))).reshape(system.n, -1).T
    assert np.all(system.evaluate(corners)["h"] < 0)


@pytest.mark.parametrize("ref", ["examples.user_systems:walled_arena", "examples.user_systems:round_arena"])
def test_the_arenas_h_lies_inside_their_safe_set(ref):
    """The Dubins car's arenas (benchmarks/dubins_walls.py): {h >= 0} inside the stated S, every state relevant."""
    system = get_system(ref)
    x = system.lo + (system.hi - system.lo) * np.random.default_rng(0).random((20_000, 3))
    inside = system.evaluate(x)["h"] >= 0
    assert inside.mean() > 0.5
    assert np.all(system.true_safe(x[inside]))
    assert system.relevant_states == (0, 1, 2)


def test_point_mass_kernel_agrees_with_braking_on_each_axis():
    """The 4-state point mass (examples.user_systems:point_mass): its closed-form kernel is where braking at full
    effort on both axes stays in S (braking is each axis's best input, and the axes are independent), away from
    the kernel's boundary; its volume matches a sample estimate; S is not invariant."""
    system = get_system("examples.user_systems:point_mass")
    assert system.n == 4 and len(system.inputs.vertices) == 4
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (4000, 4))
    claimed = system.kernel(x)
    step = 0.01
    near = np.zeros(len(x), dtype=bool)
    for d in np.vstack([np.eye(4), -np.eye(4)]):
        near |= system.kernel(x + step * d) != claimed
    x, claimed = x[~near], claimed[~near]
    assert claimed.sum() > 500 and (~claimed).sum() > 500
    simulated = braking_stays_safe(system, x, system.params["u_max"], dt=2e-3, t_max=10.0, rates=(2, 3))
    np.testing.assert_array_equal(simulated, claimed)
    z = rng.uniform(-1, 1, (400_000, 4))
    assert 16 * system.kernel(z).mean() == pytest.approx(system.kernel_area, rel=0.02)
    ev = system.evaluate(np.array([[0.999, 0.0, 0.5, 0.0]]))  # at the wall px = 1, moving out
    grad = ev["grad_h"][0]
    assert ev["h"][0] >= 0
    assert max(grad @ (ev["f"][0] + ev["g"][0] @ v) for v in system.inputs.vertices) + ev["h"][0] < -0.1
    corners = np.array(np.meshgrid(*zip(system.lo, system.hi))).reshape(4, -1).T
    assert np.all(system.evaluate(corners)["h"] < 0)
