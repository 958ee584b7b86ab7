"""Soundness attack, session 10: barriers that are invalid by a hair must never be certified (level sound).

Two false certificates were found and are fixed (each test below failed before its fix):

* a polynomial barrier over the plain angle of a periodic state (``polynomial.trig`` False) was certified
  sound: the edge rule is skipped along a periodic state, but such an h_theta is not 2 pi periodic, so C
  reached the face theta = pi and wrapped around to theta = -pi, where h_theta < 0 (Barrier.not_periodic_state;
  certify_barrier refuses it with exit code 2, prove_edge answers "error" for the loops that call it);
* an input polytope built directly (docs/systems.md) with a vertex 0.9e-12 outside U passed the vertex check
  (relative 1e-12) and the certificate used that vertex: against a drift that every input in U loses to by
  1e-13, the zero network was certified sound.  Vertices that rounding leaves outside U are now moved inside
  it (every row holds exactly, in rational arithmetic); from_halfspaces' fl(0.2) > 1/5 was one such vertex.

The other attacks found nothing; the strongest are kept as tests that could fail: a violation of size 1e-6 in a
region no grid sees (for a box U and a hexagonal U), a violation straddling the periodic wrap-around, a
polynomial C poking 1e-6 outside S, and the same barriers made valid by a small margin, which must still be
certified (so the checks did not simply get blind).
"""

from __future__ import annotations

import math
import textwrap
from fractions import Fraction

import casadi as ca
import numpy as np
import pytest
import torch

from certify.distributed import prove_distributed
from certify.edge import prove_edge
from certify.run import CertifyOptions, certify_barrier
from pcbf_verify.app.certify_cmd import certify_main
from pcbf_verify.barrier import Alpha, NeuralBarrier
from pcbf_verify.checkpoint import save_model
from pcbf_verify.errors import InputError
from pcbf_verify.polynomial import FeatureMap, PolynomialBarrier
from pcbf_verify.systems import ControlAffineSystem, InputPolytope, box_constraints, get_system, soft_min

FAST = dict(grid=200, starts=10, statistical_samples=5000, proof_max_seconds=30.0)


def _verdict(cert) -> tuple:
    return cert.verdict, cert.level, cert.exit_code


# ------------------------------------------------------------------ systems (written as docs/systems.md says)


def rotor(u_max: float = 0.5, quadratic_h: bool = False) -> ControlAffineSystem:
    """theta' = 1 (theta periodic), r' = -r + u, |u| <= u_max; S = {|r| <= 1}."""
    x = ca.SX.sym("x", 2)
    r = x[1]
    h = 1 - r**2 if quadratic_h else soft_min(box_constraints(x, [-1.0], [1.0], [1]), 20.0)
    return ControlAffineSystem(
        name="rotor",
        x=x,
        f=ca.vertcat(1.0, -r),
        g=ca.vertcat(0, 1),
        h=h,
        state_lo=(-math.pi, -1.5),
        state_hi=(math.pi, 1.5),
        inputs=InputPolytope.box([-u_max], [u_max]),
        state_names=("theta", "r"),
        input_names=("u",),
        params={"u_max": float(u_max), "quadratic_h": quadratic_h},
        periodic=(True, False),
    )


def contracting(hexagon: bool = False) -> ControlAffineSystem:
    """x' = -x + u on X = [-1.5, 1.5]^2, S the unit disc (h = 1 - |x|^2); U = [-0.1, 0.1]^2 or a hexagon."""
    x = ca.SX.sym("x", 2)
    if hexagon:
        A = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [-1, -1]], dtype=float)
        inputs = InputPolytope.from_halfspaces(A, 0.1 * np.array([1, 1, 1, 1, 1.5, 1.5]))
    else:
        inputs = InputPolytope.box([-0.1, -0.1], [0.1, 0.1])
    return ControlAffineSystem(
        name="contracting",
        x=x,
        f=-x,
        g=ca.SX.eye(2),
        h=1 - ca.sumsqr(x),
        state_lo=(-1.5, -1.5),
        state_hi=(1.5, 1.5),
        inputs=inputs,
        state_names=("x1", "x2"),
        input_names=("u1", "u2"),
        params={"hexagon": hexagon},
    )


def drift(shift: float = 0.9e-12) -> ControlAffineSystem:
    """p' = (1 + 1e-13) + u, U = [-1, 1] as half-spaces with its lower vertex given by hand as -1 - shift.

    S = C = [-1, 1] (h = 1 - p^2): at p = 1 every u in U gives p' >= 1e-13 > 0, so C is not invariant;
    only the vertex outside U "stops" the drift.
    """
    x = ca.SX.sym("x", 1)
    inputs = InputPolytope(np.array([[1.0], [-1.0]]), np.array([1.0, 1.0]), np.array([[1.0], [-1.0 - shift]]))
    return ControlAffineSystem(
        name="drift",
        x=x,
        f=ca.vertcat(1.0 + 1e-13),
        g=ca.vertcat(1.0),
        h=1 - x[0] ** 2,
        state_lo=(-2.0,),
        state_hi=(2.0,),
        inputs=inputs,
        state_names=("p",),
        input_names=("u",),
        params={"shift": float(shift)},
    )


def _network(system, hidden, layers, gamma=1.0) -> NeuralBarrier:
    """A NeuralBarrier with the given (weight, bias) per layer."""
    barrier = NeuralBarrier(system, hidden=hidden, alpha=Alpha(gamma))
    with torch.no_grad():
        for layer, (W, b) in zip(barrier.mlp.layers, layers):
            layer.weight[:] = torch.tensor(W, dtype=torch.float64)
            layer.bias[:] = torch.tensor(b, dtype=torch.float64)
    return barrier


def _zero_network(system) -> NeuralBarrier:
    torch.manual_seed(0)
    return _network(system, (2,), [(np.ones((2, system.n)), np.zeros(2)), (np.zeros((1, 2)), np.zeros(1))])


# ------------------------------------------------------------------ finding 1: h_theta not periodic in a periodic state


def _plain_angle_polynomial(system) -> PolynomialBarrier:
    """b = 0.5 + 0.2 theta/pi - r^2: valid on X, but 0.7 - r^2 at theta = pi and 0.3 - r^2 at theta = -pi."""
    fmap = FeatureMap.for_system(system, (False, False))  # theta / pi and r / 1.5, no sin/cos
    return PolynomialBarrier(system, fmap, [[0, 0], [1, 0], [0, 2]], [0.5, 0.2, -2.25])


def test_polynomial_over_a_plain_periodic_angle_is_refused():
    system = rotor()
    barrier = _plain_angle_polynomial(system)
    # The independent truth: theta' = 1 carries (pi - 1e-3, 0.8), inside C, across the seam to -pi + 1e-3, outside C.
    ev = barrier.evaluate(np.array([[math.pi - 1e-3, 0.8], [-math.pi + 1e-3, 0.8]]))
    assert ev["h_theta"][0] > 0 > ev["h_theta"][1]
    assert barrier.not_periodic_state() == "theta"
    with pytest.raises(InputError, match="not provably 2 pi periodic in the periodic state 'theta'"):
        certify_barrier(barrier, CertifyOptions(**FAST))
    # The learn-verify loops call prove_edge themselves: it must not pass (it skipped the theta faces).
    edge = prove_edge(barrier)
    assert edge.status == "error" and "theta" in edge.summary


def test_polynomial_with_sin_cos_features_on_the_periodic_state_is_still_certified():
    # b = 0.5 + 0.1 cos(theta) - r^2 (features sin, cos, r/1.5): periodic, and valid on C.
    system = rotor()
    fmap = FeatureMap.for_system(system, (True, False))
    barrier = PolynomialBarrier(system, fmap, [[0, 0, 0], [0, 1, 0], [0, 0, 2]], [0.5, 0.1, -2.25])
    assert barrier.not_periodic_state() is None
    cert = certify_barrier(barrier, CertifyOptions(**FAST))
    assert _verdict(cert) == ("certified", "sound", 0), [(c.name, c.status, c.summary) for c in cert.checks]


USER_MODULE = textwrap.dedent(
    """
    import math
    import casadi as ca
    from pcbf_verify.systems import ControlAffineSystem, InputPolytope, box_constraints, soft_min

    def rotor(u_max=0.5):
        x = ca.SX.sym("x", 2)
        h = soft_min(box_constraints(x, [-1.0], [1.0], [1]), 20.0)
        return ControlAffineSystem(
            name="rotor", x=x, f=ca.vertcat(1.0, -x[1]), g=ca.vertcat(0, 1), h=h,
            state_lo=(-math.pi, -1.5), state_hi=(math.pi, 1.5), inputs=InputPolytope.box([-u_max], [u_max]),
            state_names=("theta", "r"), input_names=("u",), params={"u_max": float(u_max)}, periodic=(True, False))
    """
)


def test_pcbf_certify_refuses_the_plain_angle_polynomial_model_file(tmp_path, monkeypatch, capsys):
    """The real command on a model file: exit 2 with one line, no report (it was certified sound, exit 0)."""
    (tmp_path / "attack10_systems.py").write_text(USER_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(__import__("sys").modules, "attack10_systems", raising=False)
    ref = "attack10_systems:rotor"
    model = tmp_path / "rotor_poly.pt"
    save_model(model, _plain_angle_polynomial(get_system(ref)), {}, {})
    code = certify_main(
        [
            str(model),
            "--system",
            ref,
            "--out",
            str(tmp_path / "report"),
            "--grid",
            "60",
            "--starts",
            "2",
            "--no-closed-loop",
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "periodic state 'theta'" in err
    assert not (tmp_path / "report").exists()


# ------------------------------------------------------------------ finding 2: a vertex of U outside U by rounding


def _exactly_in(poly: InputPolytope, v: np.ndarray) -> bool:
    return all(
        sum((Fraction(float(a)) * Fraction(float(u)) for a, u in zip(row, v)), Fraction(0)) <= Fraction(float(bi))
        for row, bi in zip(poly.A, poly.b)
    )


def test_vertex_outside_u_by_a_hair_is_not_certified():
    system = drift()
    assert all(_exactly_in(system.inputs, v) for v in system.inputs.vertices)
    barrier = _zero_network(system)  # h_theta = h = 1 - p^2
    cert = certify_barrier(barrier, CertifyOptions(**FAST))
    assert cert.verdict != "certified" and cert.exit_code != 0, [(c.name, c.status, c.summary) for c in cert.checks]


def test_enumerated_vertices_lie_in_u_exactly():
    # fl(0.2) is 1.1e-17 above 1/5: the enumerated vertex of {5 u <= 1, -u <= 1} was fl(0.2), outside U.
    poly = InputPolytope.from_halfspaces([[5.0], [-1.0]], [1.0, 1.0])
    assert all(_exactly_in(poly, v) for v in poly.vertices)
    assert poly.vertices.max() == pytest.approx(0.2, rel=1e-15)
    # A rotated square: irrational vertices, each moved inside by rounding at most.
    c, s = math.cos(0.3), math.sin(0.3)
    A = np.array([[c, s], [-s, c], [-c, -s], [s, -c]])
    poly = InputPolytope.from_halfspaces(A, [1.0, 1.0, 1.0, 1.0])
    assert len(poly.vertices) == 4 and all(_exactly_in(poly, v) for v in poly.vertices)
    assert np.allclose(np.sort(np.abs(poly.vertices @ A.T), axis=1)[:, 2:], 1.0, atol=1e-14)


# ------------------------------------------------------------------ attacks that found nothing (kept as regressions)

# A steep step of the network across x1 = -0.2 (N = 0.05 (1 + tanh(2000 (x1/1.5 + 0.2/1.5)))): grad N^2 . f
# is large and negative there, and alpha's gamma is tuned so that min c = -1e-6 (bad) or +1e-3 / +1e-4 (good),
# attained near (-0.19974, 0) in a region about 1e-5 x 1e-4 that no grid of 10^6 points hits.
STEP_LAYERS = [([[2000.0, 0.0]], [2000.0 * 0.2 / 1.5]), ([[0.05]], [0.05])]
STEP_GAMMA = {"bad": 0.782940801412873, "good_box": 0.7839882425301394, "good_hexagon": 0.78304648727985}
STEP_POINT = np.array([[-0.19974045, 0.0]])


def _step(hexagon: bool, which: str) -> NeuralBarrier:
    return _network(contracting(hexagon), (1,), STEP_LAYERS, STEP_GAMMA[which])


@pytest.mark.parametrize("hexagon", [False, True])
def test_tiny_hidden_violation_is_not_certified(hexagon):
    barrier = _step(hexagon, "bad")
    ev = barrier.evaluate(STEP_POINT)
    assert ev["h_theta"][0] > 0.9 and -1.5e-6 < ev["c"][0] < 0  # the truth, from the barrier's own evaluation
    cert = certify_barrier(barrier, CertifyOptions(**FAST))
    assert cert.verdict == "refuted" and cert.exit_code == 1
    assert cert.check("grid").status == "passed"  # the grid does not see it: the proof must
    x = np.array([ce.x for ce in cert.counterexamples])
    assert np.all(np.abs(x[:, 0] + 0.1997) < 1e-3) and np.all(np.abs(x[:, 1]) < 1e-3)


@pytest.mark.parametrize("hexagon", [False, True])
def test_the_same_step_with_a_small_positive_margin_is_certified(hexagon):
    barrier = _step(hexagon, "good_hexagon" if hexagon else "good_box")
    assert barrier.evaluate(STEP_POINT)["c"][0] > 0
    cert = certify_barrier(barrier, CertifyOptions(**FAST))
    assert _verdict(cert) == ("certified", "sound", 0), [(c.name, c.status, c.summary) for c in cert.checks]


def test_tiny_violation_is_not_passed_by_the_distributed_proof():
    result = prove_distributed(_step(False, "bad"), max_seconds=30.0)  # in-process subtrees (no Dask session)
    assert result.status != "passed", result.summary


# A step of the network in sin(theta) at theta = pi (N = 0.05 (1 + tanh(-250 sin theta))) on the rotor with
# h = 1 - r^2, U = [-0.1, 0.1]: the violation straddles the wrap-around; min c at theta = pi + 1.3952e-3 (= -pi + ...).
SEAM_LAYERS = [([[-250.0, 0.0, 0.0]], [0.0]), ([[0.05]], [0.05])]
SEAM_GAMMA = {"bad": 1.4881026760755467, "good": 1.4882041283158414}
SEAM_THETA = 3.14298787


def _seam(which: str) -> NeuralBarrier:
    return _network(rotor(0.1, quadratic_h=True), (1,), SEAM_LAYERS, SEAM_GAMMA[which])


@pytest.mark.parametrize("which", ["bad", "good"])
def test_violation_at_the_periodic_wrap_around(which):
    barrier = _seam(which)
    ev = barrier.evaluate(np.array([[SEAM_THETA - 2 * math.pi, 0.0], [SEAM_THETA, 0.0]]))
    assert ev["c"][0] == pytest.approx(ev["c"][1], abs=1e-9)  # the same state, seen from both ends of X
    cert = certify_barrier(barrier, CertifyOptions(**FAST))
    if which == "bad":
        assert -1.5e-6 < ev["c"][0] < 0
        assert cert.verdict == "refuted" and cert.exit_code == 1
        assert all(abs(abs(ce.x[0]) - math.pi) < 1e-2 for ce in cert.counterexamples)
    else:
        assert _verdict(cert) == ("certified", "sound", 0), [(c.name, c.status, c.summary) for c in cert.checks]


def test_polynomial_set_poking_out_of_s_by_a_hair_is_not_certified():
    # b = 1 + 2e-6 - |x|^2: the condition holds (c >= 1 on C) and the edge rule too, but C is the disc of
    # radius sqrt(1 + 2e-6), 1e-6 outside S.
    system = contracting()
    fmap = FeatureMap.for_system(system, (False, False))
    barrier = PolynomialBarrier(system, fmap, [[0, 0], [2, 0], [0, 2]], [1 + 2e-6, -2.25, -2.25])
    ev = barrier.evaluate(np.array([[1 + 5e-7, 0.0]]))
    assert ev["h_theta"][0] > 0 > ev["h"][0]
    cert = certify_barrier(barrier, CertifyOptions(**FAST))
    assert cert.verdict != "certified" and cert.exit_code != 0
    assert cert.check("containment").status == "failed"
