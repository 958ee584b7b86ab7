"""The interval proof: known-valid barriers are proved, known-invalid ones refuted, budgets and guards hold."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg
import torch

from benchmarks.bench_prover import chain_barrier
from certify.edge import prove_edge
from certify.prove import prove
from pcbf_verify.barrier import AnalyticBarrier, NeuralBarrier
from pcbf_verify.checkpoint import load_model
from pcbf_verify.errors import InputError
from pcbf_verify.systems import get_system
from tests.helpers import periodic_pendulum

K_GAIN = np.array([-1.0, -1.5])  # u = K x makes the double integrator stable (poles -0.5, -1)


def _lyapunov(K: np.ndarray) -> np.ndarray:
    """P with A_cl^T P + P A_cl = -I for A_cl = [[0, 1], K]."""
    A = np.array([[0.0, 1.0], K])
    return scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(2))


def _ellipse(system, P: np.ndarray, rho: float) -> AnalyticBarrier:
    x = system.x
    return AnalyticBarrier(system, rho - ca.mtimes([x.T, ca.DM(P), x]), name="lyapunov")


def _double_integrator_barrier():
    system = get_system("double_integrator")
    P = _lyapunov(K_GAIN)
    rho = 1.0 / float(K_GAIN @ np.linalg.solve(P, K_GAIN))  # max of (K x)^2 on x^T P x = rho is rho K P^-1 K^T
    return system, _ellipse(system, P, rho), P, rho


def _pendulum_barrier():
    system = get_system("inverted_pendulum")
    P = _lyapunov(K_GAIN)
    Pinv = np.linalg.inv(P)
    # On x^T P x <= rho: |theta| <= sqrt(rho Pinv_11) and |K x| <= sqrt(rho K Pinv K^T).
    rho = 1.0 / (np.sqrt(Pinv[0, 0]) + np.sqrt(K_GAIN @ Pinv @ K_GAIN)) ** 2
    return system, _ellipse(system, P, rho), P, rho


def _check_inside_kernel(system, barrier, rng, count=20000):
    """Independent truth: a valid barrier's set lies inside the analytic viability kernel."""
    x = system.sample_box(rng, count)
    inside = barrier.h(x) >= 0
    assert inside.sum() > 100
    assert np.all(system.in_kernel(x[inside]))


def test_double_integrator_lyapunov_barrier_is_proved():
    """h = rho - x^T P x with A_cl^T P + P A_cl = -I for u = K x and rho = 1 / (K P^-1 K^T).

    Proof: on C = {x^T P x <= rho}, max (K x)^2 = rho K P^-1 K^T = 1, so u = K x is in U = [-1, 1];
    grad h . (A x + B K x) = -x^T (A_cl^T P + P A_cl) x = |x|^2, hence
    c(x) >= |x|^2 + gamma h(x) > 0 on C (|x|^2 > 0 off the origin, h = rho > 0 at it).
    The ellipse lies well inside X = [-6, 6]^2, so h < 0 on the edge of X.
    """
    system, barrier, P, rho = _double_integrator_barrier()
    res = prove(barrier)
    assert res.status == "passed", res.summary
    assert res.name == "proof" and not res.counterexamples
    f = res.figures
    assert f["undecided_boxes"] == 0 and f["proved_boxes"] > 0
    assert f["proved_volume"] + f["outside_volume"] == pytest.approx(f["state_volume"], rel=1e-12)
    assert 0 < f["c_lower_bound"] <= barrier.condition(np.zeros((1, 2)))[0]
    assert len(res.artifacts["proved"]) == f["proved_boxes"] and len(res.artifacts["outside"]) == f["outside_boxes"]
    assert f["boxes_evaluated"] >= f["proved_boxes"] + f["outside_boxes"]
    edge = prove_edge(barrier)
    assert edge.status == "passed", edge.summary
    _check_inside_kernel(system, barrier, np.random.default_rng(0))
    # Margins: the bound holds for m = 0.1 (c >= min(|x|^2 + h) > 0.17 on C) but not for
    # m = 0.5, which the origin violates (c(0) = gamma rho = 0.295).
    assert prove(barrier, margin=0.1).status == "passed"
    refuted = prove(barrier, margin=0.5)
    assert refuted.status == "failed"
    cx = refuted.counterexamples[0]
    assert cx.rechecked and cx.source == "proof" and cx.c < 0.5 and cx.h_theta >= 0


def test_pendulum_feedback_linearized_barrier_is_proved():
    """Inverted pendulum with u = -sin(theta) + K x on h = rho - x^T P x.

    Proof: u cancels sin(theta), so the closed loop is the double integrator's A_cl and
    grad h . x' = |x|^2 as above.  On C, |sin theta| <= |theta| <= sqrt(rho Pinv_11) and
    |K x| <= sqrt(rho K Pinv K^T); rho = 1 / (sqrt(Pinv_11) + sqrt(K Pinv K^T))^2 makes
    their sum <= 1, so u is in U and c >= |x|^2 + gamma h > 0 on C.  omega stays below 0.51 on C,
    inside X's |omega| <= 1, so h < 0 on the edge.
    """
    system, barrier, P, rho = _pendulum_barrier()
    res = prove(barrier)
    assert res.status == "passed", res.summary
    assert prove_edge(barrier).status == "passed"
    _check_inside_kernel(system, barrier, np.random.default_rng(1))


@pytest.mark.parametrize("name", ["double_integrator", "inverted_pendulum"])
def test_safe_set_itself_is_refuted(name):
    """h_theta = h is not a barrier: S is larger than the viability kernel (states moving fast toward a wall)."""
    system = get_system(name)
    barrier = AnalyticBarrier(system, system.h)
    res = prove(barrier, max_seconds=30)
    assert res.status == "failed", res.summary
    cx = res.counterexamples[0]
    assert cx.rechecked and cx.source == "proof"
    # Independent re-evaluation through the system's own float path.
    ev = barrier.evaluate(np.array([cx.x]))
    assert ev["h_theta"][0] >= 0 and ev["c"][0] < 0
    assert abs(ev["c"][0] - cx.c) < 1e-12


def test_neural_barrier_with_zero_output_is_refuted():
    """A NeuralBarrier whose last layer is zero has MLP = 0, so h_theta = h: refuted like h itself."""
    system = get_system("double_integrator")
    torch.manual_seed(0)
    barrier = NeuralBarrier(system, hidden=(32, 32))
    with torch.no_grad():
        barrier.mlp.layers[-1].weight.zero_()
        barrier.mlp.layers[-1].bias.zero_()
    res = prove(barrier, max_seconds=30)
    assert res.status == "failed"
    cx = res.counterexamples[0]
    ev = barrier.evaluate(np.array([cx.x]))
    assert ev["h_theta"][0] >= 0 and ev["c"][0] < 0
    # The point is outside the analytic kernel: a truth independent of both evaluators.
    assert not system.in_kernel(np.array([cx.x]))[0]


def test_set_touching_the_edge_fails_edge_check():
    """h = 40 - p^2 - v^2 is positive at p = 6, |v| < 2: C reaches the edge of X = [-6, 6]^2."""
    system = get_system("double_integrator")
    x = system.x
    barrier = AnalyticBarrier(system, 40 - x[0] ** 2 - x[1] ** 2)
    res = prove_edge(barrier)
    assert res.status == "failed", res.summary
    cx = res.counterexamples[0]
    assert cx.rechecked and np.isclose(np.max(np.abs(cx.x)), 6.0)
    assert 40 - cx.x[0] ** 2 - cx.x[1] ** 2 >= 0


def test_periodic_coordinates_have_no_edge():
    """Along a periodic coordinate the edge rule does not apply; only the other faces are checked."""
    system = periodic_pendulum()
    x = system.x
    # Positive on the theta faces (theta = +-pi), negative on the omega faces.
    barrier = AnalyticBarrier(system, 0.5 - 2 * x[1] ** 2)
    res = prove_edge(barrier)
    assert res.status == "passed", res.summary
    assert {f["coordinate"] for f in res.figures["faces"]} == {"omega"}


def test_budget_leaves_boxes_undecided():
    """With too few boxes the proof is inconclusive, lists undecided boxes, and volumes add up."""
    _, barrier, _, _ = _double_integrator_barrier()
    fractions = []
    res = prove(barrier, max_boxes=40, initial_splits=4, progress=lambda f, text: fractions.append(f))
    assert res.status == "inconclusive"
    f = res.figures
    assert f["undecided_boxes"] > 0 and len(f["undecided"]) == min(f["undecided_boxes"], 200)
    total = f["proved_volume"] + f["outside_volume"] + f["undecided_volume"]
    assert total == pytest.approx(f["state_volume"], rel=1e-12)
    assert fractions and all(0 <= a <= b <= 1 for a, b in zip(fractions, fractions[1:]))
    # Undecided boxes must cover the parts of C not proved: the origin lies in C.
    und = res.artifacts["undecided"]
    prv = res.artifacts["proved"]
    covered = lambda boxes, p: np.any(np.all((boxes[:, 0] <= p) & (p <= boxes[:, 1]), axis=1))  # noqa: E731
    assert covered(und, np.zeros(2)) or covered(prv, np.zeros(2))


def test_high_dimension_is_skipped():
    """Above MAX_PROOF_DIM (six) states the proof is skipped with a reason, not attempted."""
    system = get_system("quadrotor")
    barrier = NeuralBarrier(system, hidden=(8,))
    res = prove(barrier)
    assert res.status == "skipped" and "12" in res.summary and "statistical" in res.summary
    assert prove_edge(barrier).status == "skipped"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"margin": float("nan")},
        {"level": float("inf")},
        {"max_boxes": 0},
        {"batch": -1},
        {"max_seconds": 0},
        {"initial_splits": "four"},
        {"initial_splits": [4]},
        {"initial_splits": 0},
        {"margin": "0.1"},
    ],
)
def test_bad_arguments_raise_input_error(kwargs):
    """Bad arguments are an InputError (one line, exit code 2 in the CLI), never a traceback deeper down."""
    _, barrier, _, _ = _double_integrator_barrier()
    with pytest.raises(InputError):
        prove(barrier, **kwargs)


def _mlp_sx(barrier, x):
    """The barrier's MLP rebuilt in CasADi SX from its float64 weights (features as NeuralBarrier)."""
    center, scale = barrier.center.numpy(), barrier.scale.numpy()
    feats = []
    for i, periodic in enumerate(barrier.periodic):
        feats += [ca.sin(x[i]), ca.cos(x[i])] if periodic else [(x[i] - center[i]) / scale[i]]
    z = ca.vertcat(*feats)
    act = {"tanh": ca.tanh, "silu": lambda y: y / (1 + ca.exp(-y)), "softplus": lambda y: ca.log1p(ca.exp(y))}[
        barrier.activation
    ]
    weights = barrier.weights()
    for W, b in weights[:-1]:
        z = act(ca.mtimes(ca.DM(W), z) + ca.DM(b))
    W, b = weights[-1]
    return ca.mtimes(ca.DM(W), z) + ca.DM(b)


def _di_with_heading():
    """The double integrator (p, v) beside a periodic heading psi with psi' = sin(psi) (X: psi in [-pi, pi]).

    The ellipse of _double_integrator_barrier in (p, v) is a valid barrier here too (c does not see psi),
    and a network of this system reads sin psi, cos psi: the periodic features inside a proof.
    """
    from pcbf_verify.systems import ControlAffineSystem, InputPolytope

    base, _, P, rho = _double_integrator_barrier()
    x = ca.SX.sym("x", 3)
    pv = x[1:]
    system = ControlAffineSystem(
        name="di_heading",
        x=x,
        f=ca.vertcat(ca.sin(x[0]), x[2], 0),
        g=ca.vertcat(0, 0, 1),
        h=ca.substitute(base.h, base.x, pv),
        state_lo=(-np.pi, *base.state_lo),
        state_hi=(np.pi, *base.state_hi),
        inputs=InputPolytope.box([-1.0], [1.0]),
        state_names=("psi", "p", "v"),
        input_names=("u",),
        periodic=(True, False, False),
    )
    return system, AnalyticBarrier(system, rho - ca.mtimes([pv.T, ca.DM(P), pv])), P, rho


@pytest.mark.parametrize("name, activation, periodic", [("double_integrator", "tanh", False), ("di_heading", "silu", True)])
def test_network_on_a_system_built_around_it_is_proved(name, activation, periodic):
    """A random network is a valid delta for the system whose h is  e + MLP^2  (e the Lyapunov ellipse).

    Proof: h_theta = h - MLP^2 = e exactly, and e is a valid barrier (the two tests above), so
    the proof must pass; it has to see through the cancellation of MLP^2, which exercises the
    network's matrix-form value, Jacobian and Hessian bounds and the mean-value form.
    """
    from dataclasses import replace

    base, ellipse, P, rho = _double_integrator_barrier() if name == "double_integrator" else _di_with_heading()
    assert base.periodic[0] == periodic
    torch.manual_seed(4)
    probe = NeuralBarrier(base, hidden=(16, 16), activation=activation)
    x = base.x
    e = ellipse.expression
    system = replace(base, h=e + _mlp_sx(probe, x) ** 2)
    barrier = NeuralBarrier(system, hidden=(16, 16), activation=activation)
    barrier.load_state_dict(probe.state_dict())
    pts = system.sample_box(np.random.default_rng(3), 500)
    assert np.allclose(barrier.h(pts), ellipse.h(pts), atol=1e-12)  # the construction holds numerically
    res = prove(barrier, max_seconds=60)
    assert res.status == "passed", res.summary
    assert prove_edge(barrier).status == "passed"


def _three_state_system():
    """Double integrator plus a stable state z' = -z, X = [-3, 3]^3, U = [-1, 1]."""
    from pcbf_verify.systems import ControlAffineSystem, InputPolytope, box_constraints, soft_min

    x = ca.SX.sym("x", 3)
    return ControlAffineSystem(
        name="di_plus_decay",
        x=x,
        f=ca.vertcat(x[1], 0, -x[2]),
        g=ca.vertcat(0, 1, 0),
        h=soft_min(box_constraints(x, [-2.5] * 3, [2.5] * 3, [0, 1, 2]), 20.0),
        state_lo=(-3.0,) * 3,
        state_hi=(3.0,) * 3,
        inputs=InputPolytope.box([-1.0], [1.0]),
        state_names=("p", "v", "z"),
        input_names=("u",),
    )


def test_three_dimensional_lyapunov_barrier_is_proved():
    """Three states: A_cl = diag([[0, 1], K], -1) with u = K x, P from A_cl^T P + P A_cl = -I.

    Proof as for the double integrator: rho = 1 / (K P^-1 K^T) keeps u = K x in U on the ellipse
    and grad h . x' = |x|^2, so c >= |x|^2 + gamma h > 0 on C.  The neural path runs too: a random
    network on the system with h = e + MLP^2 has h_theta = e.
    """
    from dataclasses import replace

    system = _three_state_system()
    K3 = np.array([K_GAIN[0], K_GAIN[1], 0.0])
    A = np.array([[0.0, 1.0, 0.0], K3, [0.0, 0.0, -1.0]])
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(3))
    rho = 1.0 / float(K3 @ np.linalg.solve(P, K3))
    x = system.x
    e = rho - ca.mtimes([x.T, ca.DM(P), x])
    res = prove(AnalyticBarrier(system, e))
    assert res.status == "passed", res.summary
    assert prove_edge(AnalyticBarrier(system, e)).status == "passed"
    torch.manual_seed(2)
    probe = NeuralBarrier(system, hidden=(8, 8), activation="softplus")
    built = replace(system, h=e + _mlp_sx(probe, x) ** 2)
    barrier = NeuralBarrier(built, hidden=(8, 8), activation="softplus")
    barrier.load_state_dict(probe.state_dict())
    res = prove(barrier, max_seconds=60)
    assert res.status == "passed", res.summary
    # And the refutation side in 3-D: h itself is not a barrier.
    assert prove(AnalyticBarrier(system, system.h), max_seconds=30).status == "failed"


@pytest.mark.parametrize("make", [_double_integrator_barrier, _pendulum_barrier])
def test_proved_margin_is_tight_against_a_dense_grid(make):
    """The proof reaches within 0.005 of the sampled minimum of c on C, and refutes margins above it.

    A sound proof at margin m needs min_C c >= m, and the grid minimum is at or above the true minimum,
    so passing at grid_min - 0.005 is consistent; a margin above the grid minimum must be refuted.
    """
    system, barrier, P, rho = make()
    half = np.sqrt(rho * np.diag(np.linalg.inv(P)))  # the ellipse's bounding box
    g0, g1 = np.linspace(-half[0], half[0], 401), np.linspace(-half[1], half[1], 401)
    grid = np.stack(np.meshgrid(g0, g1, indexing="ij"), -1).reshape(-1, 2)
    ev = barrier.evaluate(grid)
    grid_min = ev["c"][ev["h_theta"] >= 0].min()
    assert prove(barrier, margin=grid_min - 0.005).status == "passed"
    res = prove(barrier, margin=grid_min + 0.002)
    assert res.status == "failed" and res.counterexamples[0].c < grid_min + 0.002


def test_level_selects_the_set():
    """h_theta = h on the double integrator is refuted at level 0 but proved at level 0.9.

    Proof for level 0.9: the soft-min h is below every normalized face (5 -+ p)/5, (5 -+ v)/5,
    so h >= 0.9 gives |p|, |v| <= 0.5; grad h is a convex combination of the faces' gradients,
    so |dh/dp| <= 1/5 and |grad h . f| = |dh/dp v| <= 0.1, hence c >= gamma h - 0.1 >= 0.8.
    """
    system = get_system("double_integrator")
    barrier = AnalyticBarrier(system, system.h)
    assert prove(barrier, level=0.0, max_seconds=30).status == "failed"
    res = prove(barrier, level=0.9, margin=0.7)
    assert res.status == "passed", res.summary
    assert res.figures["c_lower_bound"] >= 0.7


def test_margin_attained_exactly_is_inconclusive():
    """At margin m = min_C c, attained at the origin (c(0) = gamma rho exactly), nothing can be shown.

    The claim c >= m holds but no box around the origin has lb(c) >= m, and no point has c < m:
    the honest answer is inconclusive, with the undecided boxes around the origin.
    """
    _, barrier, _, rho = _double_integrator_barrier()
    assert barrier.condition(np.zeros((1, 2)))[0] == rho
    res = prove(barrier, margin=rho, max_boxes=6000)
    assert res.status == "inconclusive", res.summary
    und = res.artifacts["undecided"]
    assert np.any(np.all((und[:, 0] <= 0) & (0 <= und[:, 1]), axis=1))
    assert not res.counterexamples


def _saturating_network_barrier(system, seed: int, activation: str = "tanh"):
    torch.manual_seed(seed)
    barrier = NeuralBarrier(system, hidden=(16, 16), activation=activation)
    with torch.no_grad():
        barrier.mlp.layers[-1].weight.mul_(0.3)
    return barrier


@pytest.mark.parametrize("name", ["double_integrator", "inverted_pendulum"])
def test_linear_bounds_keep_verdicts_and_save_boxes(name):
    """Linear bounds and the gap split give the interval prover's verdict, with no more boxes on a refuted case."""
    system = get_system(name)
    barrier = _saturating_network_barrier(system, 4)
    plain = prove(barrier, max_seconds=60, linear=False, split="widest")
    fast = prove(barrier, max_seconds=60, linear=True, split="gap")
    assert plain.status == fast.status
    assert fast.figures["linear_bounds"] and not plain.figures["linear_bounds"]
    if fast.status == "failed":
        ev = barrier.evaluate(np.array([fast.counterexamples[0].x]))
        assert ev["h_theta"][0] >= 0 and ev["c"][0] < 0


def test_linear_bounds_prove_the_three_state_network_barrier_with_fewer_boxes():
    """A valid-by-construction 3-state barrier h - N^2 (benchmarks/bench_prover.py) is proved either way."""
    barrier = chain_barrier(3, 16)
    plain = prove(barrier, max_seconds=60, linear=False, split="widest")
    fast = prove(barrier, max_seconds=60, linear=True, split="gap")
    assert plain.status == fast.status == "passed", (plain.summary, fast.summary)
    assert fast.figures["boxes_evaluated"] <= plain.figures["boxes_evaluated"]


def test_linear_budget_ends_inconclusive_never_certified():
    """The committed double-integrator model: a proof cut short is inconclusive with its undecided boxes listed;
    in full it passes with linear bounds (and the second-order form) in fewer boxes than intervals alone (the
    same verdict)."""
    barrier = load_model("reports/double_integrator/model.pt").barrier
    short = prove(barrier, max_boxes=1500, linear=True, split="gap")
    assert short.status == "inconclusive" and short.figures["undecided_boxes"] > 0 and short.figures["undecided"]
    plain = prove(barrier, max_seconds=120, linear=False, split="widest", second_order=False)  # intervals alone
    fast = prove(barrier, max_seconds=120, linear=True, split="gap")
    assert plain.status == fast.status == "passed"
    assert fast.figures["boxes_evaluated"] < 0.7 * plain.figures["boxes_evaluated"]


def test_unknown_split_rule_is_an_input_error():
    _, barrier, _, _ = _double_integrator_barrier()
    with pytest.raises(InputError):
        prove(barrier, split="random")



def test_a_condition_tight_at_points_of_c_ends_inconclusive_and_says_why():
    """A car that can stop, in its lane: y' = v sin(psi), psi' = w, (v, w) in [-1, 1]^2, h_theta = h = 1 - y^2.

    c = 2 |y sin(psi)| + (1 - y^2) >= 0 on C, but c = 0 at the walls' points heading along them (y = +-1, psi = 0
    or pi): the heading has no effect on h there, and no speed moves y.  At margin 0 the claim is c > 0, so the proof
    runs to its end with only boxes too thin to split around those points, and its summary says the condition is
    tight there.  Never passed, never refuted.
    """
    from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope

    x = ca.SX.sym("x", 2)
    system = ControlAffineSystem(
        name="stopping_lane", x=x, f=ca.vertcat(0, 0), g=ca.horzcat(ca.vertcat(ca.sin(x[1]), 0), ca.vertcat(0, 1)),
        h=1 - x[0] ** 2, state_lo=(-1.25, -np.pi), state_hi=(1.25, np.pi),
        inputs=InputPolytope.box([-1.0, -1.0], [1.0, 1.0]), state_names=("y", "psi"), input_names=("v", "w"),
        periodic=(False, True))
    barrier = NeuralBarrier(system, hidden=(4,))
    with torch.no_grad():
        barrier.mlp.layers[-1].weight.zero_()
        barrier.mlp.layers[-1].bias.zero_()
    np.testing.assert_allclose(barrier.condition(np.array([[1.0, 0.0], [-1.0, np.pi]])), 0.0, atol=1e-12)
    res = prove(barrier, margin=0.0, max_boxes=200_000)
    assert res.status == "inconclusive", res.summary
    assert res.figures["stopped_by"] == "done" and not res.counterexamples
    centres = res.artifacts["undecided"].mean(axis=1)
    assert np.all(np.abs(np.abs(centres[:, 0]) - 1) < 1e-6)  # every box left sits on a wall ...
    assert np.all(np.abs(np.sin(centres[:, 1])) < 1e-6)  # ... heading along it
    assert "too thin to split further" in res.summary and "c > 0 (strictly, at margin 0)" in res.summary
