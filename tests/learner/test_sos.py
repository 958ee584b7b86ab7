"""SOS synthesis (learner/sos.py): a case with a closed-form answer, refusal of non-polynomial systems, and the
prover deciding (certifying the synthesized barrier, refuting a perturbed one)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from certify.containment import prove_inside_safe_set
from certify.edge import prove_edge
from certify.prove import prove
from certify.run import CertifyOptions, certify_barrier
from learner.sos import SOSConfig, sos_data, synthesize
from pcbf_verify.app import train_cmd
from pcbf_verify.errors import InputError
from pcbf_verify.polynomial import PolynomialBarrier
from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope, box_constraints, soft_min

LAMBDA, U_MAX = 1.0, 1.0  # x' = LAMBDA x + u, |u| <= U_MAX: the viability kernel of S is |x| <= U_MAX / LAMBDA


def unstable_scalar() -> ControlAffineSystem:
    """x' = x + u, |u| <= 1, S = [-2, 2] inside X = [-3, 3].

    Closed form: for |x| > 1 every input lets |x| grow, for |x| <= 1 u = -x holds it, so the kernel (the
    largest control-invariant subset of S, and the largest invariant interval = ellipse in 1-D) is [-1, 1].
    """
    x = ca.SX.sym("x", 1)
    return ControlAffineSystem(
        name="unstable_scalar", x=x, f=LAMBDA * x, g=ca.DM([[1.0]]) + 0 * x,
        h=soft_min(box_constraints(x, [-2.0], [2.0], [0]), 20.0),
        state_lo=(-3.0,), state_hi=(3.0,), inputs=InputPolytope.box([-U_MAX], [U_MAX]),
        state_names=("x",), input_names=("u",), safe_box=((-2.0,), (2.0,)),
        reference="tests.learner.test_sos:unstable_scalar",
    )


def unstable_scalar_required(lo: float = 0.9, hi: float = 0.95) -> ControlAffineSystem:
    """The unstable scalar with the required box [lo, hi] (inside the kernel [-1, 1] by default, not for lo > 1)."""
    import dataclasses

    return dataclasses.replace(unstable_scalar(), required=(((lo,), (hi,)),),
                               reference="tests.learner.test_sos:unstable_scalar_required")


def tanh_system() -> ControlAffineSystem:
    """A system whose drift is not polynomial (tanh)."""
    x = ca.SX.sym("x", 2)
    return ControlAffineSystem(
        name="tanh_system", x=x, f=ca.vertcat(x[1], ca.tanh(x[0])), g=ca.vertcat(0, 1),
        h=soft_min(box_constraints(x, [-1.0, -1.0], [1.0, 1.0], [0, 1]), 20.0),
        state_lo=(-2.0, -2.0), state_hi=(2.0, 2.0), inputs=InputPolytope.box([-1.0], [1.0]),
        state_names=("a", "b"), input_names=("u",), safe_box=((-1.0, -1.0), (1.0, 1.0)),
        reference="tests.learner.test_sos:tanh_system",
    )


def _zero_set(barrier: PolynomialBarrier) -> tuple[float, float]:
    """The interval {b >= 0} of a 1-D barrier, from a fine grid of X (spacing 1e-4)."""
    x = np.linspace(-3, 3, 60001)[:, None]
    inside = x[barrier.h(x) >= 0, 0]
    return float(inside.min()), float(inside.max())


@pytest.fixture(scope="module")
def scalar_result():
    return synthesize(unstable_scalar(), SOSConfig(degree=2, iterations=30))


def test_sos_finds_the_closed_form_kernel(scalar_result):
    lo, hi = _zero_set(scalar_result.barrier)
    kernel = U_MAX / LAMBDA
    # Never beyond the kernel (up to the grid spacing), and the alternation grows it close to the kernel.
    assert -kernel - 1e-4 <= lo and hi <= kernel + 1e-4
    assert hi - lo >= 2 * 0.95 * kernel
    assert scalar_result.figures["largest_block"] >= 2 and scalar_result.figures["solver_seconds"] > 0
    assert scalar_result.history["fraction_of_S"][-1] > scalar_result.history["fraction_of_S"][0]


def test_the_prover_certifies_the_sos_barrier(scalar_result):
    barrier = scalar_result.barrier
    assert prove(barrier, max_seconds=20.0).status == "passed"
    assert prove_edge(barrier).status == "passed"
    assert prove_inside_safe_set(barrier, max_seconds=20.0).status == "passed"


def test_the_prover_refutes_a_perturbed_polynomial(scalar_result):
    b = scalar_result.barrier
    # Raise the constant term: {b >= 0} now reaches past |x| = 1, where no input keeps the state.
    exps, coefs = b.exponents.copy(), b.coefficients.copy()
    const = np.flatnonzero(exps.sum(axis=1) == 0)
    coefs[const] += 0.5 * abs(coefs[const])
    bad = PolynomialBarrier(b.system, b.fmap, exps, coefs, b.alpha)
    assert _zero_set(bad)[1] > 1.05
    cert = certify_barrier(bad, CertifyOptions(grid=400, starts=5, proof_max_seconds=10.0))
    assert cert.verdict == "refuted" and cert.exit_code == 1
    for ce in cert.counterexamples:
        # Independent truth: outside the kernel |x| > 1 (where every input lets |x| grow), and the
        # condition recomputed from the stored monomials by central differences is below 0.
        x = ce.x[0]
        assert abs(x) > U_MAX / LAMBDA
        db = (bad.h(np.array([[x + 1e-6]]))[0] - bad.h(np.array([[x - 1e-6]]))[0]) / 2e-6
        c = max(db * (LAMBDA * x + u) for u in (-U_MAX, U_MAX)) + bad.alpha.gamma * bad.h(np.array([[x]]))[0]
        assert c < 0


def test_the_containment_proof_fails_on_a_set_leaving_s():
    system = unstable_scalar()
    data = sos_data(system, 0.0)
    # b = 1 - (x/2.5)^2: {b >= 0} = [-2.5, 2.5] leaves S = [-2, 2]
    bar = PolynomialBarrier(system, data.fmap, [[0], [2]], [1.0, -(3.0 / 2.5) ** 2])
    check = prove_inside_safe_set(bar, max_seconds=10.0)
    assert check.status == "failed"
    w = check.figures["witness"]
    assert abs(w["x"][0]) > 2.0 and w["h_theta"] >= 0 and w["h"] < 0


def test_non_polynomial_systems_are_refused_naming_the_operation():
    with pytest.raises(InputError, match="tanh"):
        sos_data(tanh_system(), 0.01)
    # The catalog's h is a soft-min (exp, log): refused only where no safe box says what S is.
    from pcbf_verify.systems import get_system

    data = sos_data(get_system("inverted_pendulum"), 0.01)
    assert data.safe_from == "safe box" and data.fmap.trig == (True, False) and len(data.ideal) == 1


def test_pcbf_train_sos_refuses_a_non_polynomial_system_with_one_line(tmp_path, capsys):
    code = train_cmd.main(["tests.learner.test_sos:tanh_system", "--method", "sos", "-o", str(tmp_path / "m.pt")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "tanh" in err[0]
    assert not (tmp_path / "m.pt").exists()


def test_the_filters_run_on_a_polynomial_barrier():
    from pcbf_verify.filters.study import closed_loop_study
    from pcbf_verify.systems import get_system

    system = get_system("double_integrator")
    barrier = synthesize(system, SOSConfig(degree=2, iterations=2)).barrier
    entry, runs = closed_loop_study(barrier, count=4, t_final=2.0, predictive=False)
    qp = [row for row in entry["rows"] if row["filter"] == "cbf_qp"]
    assert qp and entry["passed"] is True and all(row["left_C"] == 0 and row["left_S"] == 0 for row in qp)
    # Independent of the filter's own account: every simulated state of the CBF-QP runs is in the kernel.
    states = np.concatenate([r.x.reshape(-1, 2) for r in runs if r.name.startswith("cbf_qp")])
    assert system.in_kernel(states).all()


def drifting_scalar(push: float = 0.5) -> ControlAffineSystem:
    """x' = x + push + u, |u| <= 1, S = [-2, 2]: held at the centre x = 0 by u = -push only.

    Closed form: x' = 0 needs u = -(x + push) in [-1, 1], and outside that interval every input lets x run
    away, so the kernel is [-1 - push, 1 - push] (for |push| < 1).
    """
    x = ca.SX.sym("x", 1)
    return ControlAffineSystem(
        name="drifting_scalar", x=x, f=x + push, g=ca.DM([[1.0]]) + 0 * x,
        h=soft_min(box_constraints(x, [-2.0], [2.0], [0]), 20.0),
        state_lo=(-3.0,), state_hi=(3.0,), inputs=InputPolytope.box([-U_MAX], [U_MAX]),
        state_names=("x",), input_names=("u",), safe_box=((-2.0,), (2.0,)), params={"push": float(push)},
    )


def test_an_equilibrium_held_by_a_nonzero_input_starts_the_synthesis():
    data = sos_data(drifting_scalar(0.5), 0.0)
    np.testing.assert_allclose(data.equilibrium_input, [-0.5], atol=1e-12)
    result = synthesize(drifting_scalar(0.5), SOSConfig(degree=2, iterations=30))
    lo, hi = _zero_set(result.barrier)
    assert -1.5 - 1e-4 <= lo and hi <= 0.5 + 1e-4  # inside the closed-form kernel [-1.5, 0.5] ...
    assert hi - lo >= 0.95 * 2.0  # ... and close to all of it
    assert prove(result.barrier, max_seconds=20.0).status == "passed"


def test_an_equilibrium_that_needs_an_input_outside_u_is_refused():
    with pytest.raises(InputError, match=r"strictly inside U .*u = \[-3.0\] on or outside U"):
        sos_data(drifting_scalar(3.0), 0.0)
    from pcbf_verify.systems import get_system

    system = get_system("planar_quadrotor")  # hovers at the centre of the room on half its thrust per rotor
    np.testing.assert_allclose(sos_data(system, 0.01).equilibrium_input, [system.params["mass"] * 9.81 / 2] * 2)


def test_the_sos_synthesis_holds_the_required_states_and_the_prover_agrees():
    """A required box near the kernel's edge ([0.9, 0.95] of the kernel [-1, 1]) ends inside {b >= 0}, proved by the
    certifier's own check; a required box outside the kernel ([1.5, 1.6]) cannot be held by any barrier, and the
    synthesis still ends (its set does not claim the box, and the check fails)."""
    from certify.required import prove_required

    held = unstable_scalar_required()
    result = synthesize(held, SOSConfig(degree=2, iterations=30))
    box = np.linspace(0.9, 0.95, 51)[:, None]
    assert np.all(result.barrier.h(box) > 0)
    assert prove_required(result.barrier).status == "passed"
    assert prove(result.barrier, max_seconds=20.0).status == "passed"
    lo, hi = _zero_set(result.barrier)
    assert -1 - 1e-4 <= lo and hi <= 1 + 1e-4  # still inside the closed-form kernel
    outside = unstable_scalar_required(1.5, 1.6)
    result = synthesize(outside, SOSConfig(degree=2, iterations=30))
    assert np.all(result.barrier.h(np.linspace(1.5, 1.6, 11)[:, None]) < 0)
    assert prove_required(result.barrier).status == "failed"
