"""Sampled-data CBF-QP and the observation of hold intervals, checked against independent truths.

Truths used: brute force over a fine grid of U (the one-input projection), finite
differences of c_u along an RK4 trajectory (the drift rate from CasADi's Hessian),
a closed-form trajectory (a dip between samples), the closed form vs the sequential
QPs, and the LQR quadratic barrier (valid by construction, tested in test_filters.py)
in closed loop.
"""

from __future__ import annotations

import numpy as np
import pytest

from pcbf_verify.barrier import Alpha, AnalyticBarrier, NeuralBarrier
from pcbf_verify.errors import InputError
from pcbf_verify.filters import CBFQP, Unfiltered, lie_derivatives, lqr_backup, sample_in_set, simulate
from pcbf_verify.filters.simulate import rk4_step
from pcbf_verify.systems import get_system
from pcbf_verify.systems.polytope import InputPolytope


@pytest.fixture(scope="module")
def lqr_barrier(pend):
    return lqr_backup(pend).barrier(gamma=1.0)


def push_out(system):
    """u_des = the vertex that lowers h fastest (the report's push-out reference, rebuilt here)."""
    V = system.inputs.vertices

    def u_des(t, x):
        ev = system.evaluate(np.atleast_2d(x))
        lg = np.einsum("ni,nij->nj", ev["grad_h"], ev["g"])
        return V[np.argmin(lg @ V.T, axis=1)]

    return u_des


def test_one_input_projection_matches_brute_force(dint):
    b = AnalyticBarrier(dint, 1 - (dint.x[0] / 5) ** 2, alpha=Alpha(gamma=1.0))
    f = CBFQP(b, dt=0.05)
    grid = np.linspace(-1, 1, 200001)  # spacing 1e-5
    rng = np.random.default_rng(0)
    seen = {"feasible": 0, "infeasible": 0}
    for _ in range(300):
        a, bb, A2, B2, C2 = rng.normal(size=5) * np.array([1, 1, 1, 1, 2])
        u_ref = rng.uniform(-1.5, 1.5)
        u, ok = f.project_1d(a, bb, A2, B2, C2, u_ref)
        g = np.minimum(a + bb * grid, A2 + B2 * grid + C2 * grid**2)
        g_u = min(a + bb * u, A2 + B2 * u + C2 * u * u)
        assert -1 <= u <= 1
        seen["feasible" if np.any(g >= 0) else "infeasible"] += 1
        if np.any(g >= 0):
            assert ok and g_u >= -1e-9
            # Nearest feasible point: no grid point that meets the constraints is closer (up to the spacing).
            assert abs(u - u_ref) <= np.min(np.abs(grid[g >= 0] - u_ref)) + 1e-5
        elif not ok:  # no grid point is feasible: the best input maximizes the smaller constraint
            assert g_u >= g.max() - 1e-9
    assert seen["feasible"] > 50 and seen["infeasible"] > 20  # both branches really ran


def test_drift_rate_equals_finite_difference_along_the_held_flow(pend):
    torch_seed = 3
    import torch

    torch.manual_seed(torch_seed)
    b = NeuralBarrier(pend, hidden=(8, 8), activation="tanh")
    f = CBFQP(b, dt=0.02, hold_factor=1.0)
    x = sample_in_set(pend, lambda z: np.ones(len(z)), 5, np.random.default_rng(1))
    h, a, lg, A2, B2, C2 = f.sampled_data(x)
    for u0 in (-3.0, 0.7, 3.0):
        u = np.full((len(x), 1), u0)
        rate = ((A2 - a) + (B2 - lg)[:, 0] * u0 + C2[:, 0, 0] * u0**2) / 0.02  # p + q u + R u^2
        eps = 1e-5

        def c_u(z, u0=u0):
            hh, lf, lgg = lie_derivatives(b, z)  # torch autograd path, independent of the CasADi Hessian
            return lf + lgg[:, 0] * u0 + hh

        fd = (c_u(rk4_step(pend, x, u, eps, 0.0)) - c_u(rk4_step(pend, x, u, -eps, 0.0))) / (2 * eps)
        assert np.abs(rate - fd).max() < 1e-5 * (1 + np.abs(fd).max())


def test_dip_between_samples_is_observed(dint):
    # p(t) = v0 t - t^2/2 under u = -1 from (0, 0.5): p = 0 at both samples t = 0 and 1, p = 1/8 at t = 1/2.
    b = AnalyticBarrier(dint, 0.01 - dint.x[0] ** 2, alpha=Alpha(gamma=1.0))
    x0 = np.array([[0.0, 0.5]])
    r = simulate(dint, Unfiltered(dint, safety=b), lambda t, x: np.full((len(x), 1), -1.0), x0, 1.0, dt=1.0,
                 safety=b, observe=2)
    assert r.figures["min_h_theta_samples"] == pytest.approx(0.01, abs=1e-12)
    assert r.figures["min_h_theta"] == pytest.approx(0.01 - (1 / 8) ** 2, abs=1e-12)  # RK4 is exact here
    assert r.figures["left_C"] == 1.0  # the dip leaves C although every sample is inside
    assert np.array_equal(r.h_theta_fine[:, ::2], r.h_theta)
    samples_only = simulate(dint, Unfiltered(dint, safety=b), lambda t, x: np.full((len(x), 1), -1.0), x0, 1.0,
                            dt=1.0, safety=b, observe=1)
    assert samples_only.figures["left_C"] == 0.0  # what the old simulation saw


def test_plain_qp_leaves_C_under_hold_and_sampled_data_qp_keeps_it(pend, lqr_barrier):
    x0 = sample_in_set(pend, lqr_barrier.h, 6, np.random.default_rng(0))
    dt = 0.05
    plain = simulate(pend, CBFQP(lqr_barrier), push_out(pend), x0, 3.0, dt=dt)
    sampled = simulate(pend, CBFQP(lqr_barrier, dt=dt), push_out(pend), x0, 3.0, dt=dt)
    # The plain filter meets the condition at every sample and still settles below 0, far beyond the tolerance.
    assert plain.figures["left_C"] > 0 and plain.figures["min_h_theta"] < -10 * plain.figures["tolerance_C"]
    f = sampled.figures
    # Independent of the study's counts: h_theta re-evaluated at every observed state.
    h_obs = lqr_barrier.h(sampled.fine_states().reshape(-1, pend.n))
    assert h_obs.min() >= 0 and f["left_C"] == 0.0 and f["steps_infeasible_in_C"] == 0
    assert f["modes"].get("infeasible", 0) == 0 and f["modes"].get("outside", 0) == 0
    # Every applied input meets the tightened constraint at its sample.
    qp = CBFQP(lqr_barrier, dt=dt)
    X = sampled.x[:, :-1].reshape(-1, pend.n)
    U = sampled.u.reshape(-1, 1)[:, 0]
    h, a, lg, A2, B2, C2 = qp.sampled_data(X)
    assert np.all(a + lg[:, 0] * U >= -1e-7) and np.all(A2 + B2[:, 0] * U + C2[:, 0, 0] * U**2 >= -1e-7)
    assert np.all(np.abs(sampled.u) <= 3.0)


def test_sequential_qps_agree_with_the_closed_form(pend, lqr_barrier):
    cf = CBFQP(lqr_barrier, dt=0.05, method="closed_form")
    sq = CBFQP(lqr_barrier, dt=0.05, method="qp")
    rng = np.random.default_rng(2)
    x = sample_in_set(pend, lqr_barrier.h, 40, rng)
    u_des = rng.uniform(-4, 4, size=(40, 1))
    r_cf, r_sq = cf(x, u_des), sq(x, u_des)
    _, a, lg, A2, B2, C2 = cf.sampled_data(x)
    assert np.sum(r_cf.mode == "active") > 20  # the tightened constraint really moved u_des
    for i in range(len(x)):
        if r_cf.mode[i] == "infeasible":
            continue
        u = r_sq.u[i, 0]
        assert a[i] + lg[i, 0] * u >= -1e-6 and A2[i] + B2[i, 0] * u + C2[i, 0, 0] * u**2 >= -1e-6
        # The closed form is the exact projection: the QP path can only be as close to u_des, not closer.
        assert abs(r_cf.u[i, 0] - u_des[i, 0]) <= abs(u - u_des[i, 0]) + 1e-6
        if C2[i, 0, 0] <= 0:  # a convex feasible interval: both find the same projection
            assert abs(r_cf.u[i, 0] - u) < 1e-5


def test_sampled_infeasible_is_reported_and_brakes(dint):
    b = AnalyticBarrier(dint, 1 - (dint.x[0] / 5) ** 2, alpha=Alpha(gamma=1.0))
    x = np.array([[4.5, 4.0], [0.0, 0.0]])
    for method in ("closed_form", "qp"):
        res = CBFQP(b, dt=0.02, method=method)(x, np.array([[1.0], [0.3]]))
        assert res.h_theta[0] > 0 and not res.feasible[0] and res.mode[0] == "infeasible"
        assert res.u[0, 0] == pytest.approx(-1.0)
        assert res.feasible[1] and res.mode[1] == "nominal" and res.u[1, 0] == pytest.approx(0.3)


def test_bad_sampled_arguments_fail_clearly(dint, lqr_barrier, pend):
    b = AnalyticBarrier(dint, 1 - (dint.x[0] / 5) ** 2)
    for bad in (0.0, -0.1, float("nan"), float("inf")):
        with pytest.raises(InputError, match="control period"):
            CBFQP(b, dt=bad)
    with pytest.raises(InputError, match="hold_factor"):
        CBFQP(b, dt=0.02, hold_factor=0.5)
    with pytest.raises(InputError, match="dt = 0.02"):  # a filter designed for 0.02 s is not run at 0.01 s
        simulate(pend, CBFQP(lqr_barrier, dt=0.02), push_out(pend), np.zeros((1, 2)), 0.1, dt=0.01)
    with pytest.raises(InputError, match="observe"):
        simulate(pend, CBFQP(lqr_barrier), push_out(pend), np.zeros((1, 2)), 0.1, dt=0.01, observe=0)
    with pytest.raises(InputError, match="dt"):
        CBFQP(b).sampled_data(np.zeros((1, 2)))
    with pytest.raises(InputError, match="finite"):
        CBFQP(b, dt=0.02)(np.array([[np.nan, 0.0]]), np.zeros((1, 1)))


def test_several_inputs_meet_the_tightened_constraint():
    """Quadrotor (4 inputs, 16 vertices): every accepted input meets c_u >= 0 and psi >= 0, psi by finite differences."""
    import torch

    quad = get_system("quadrotor")
    torch.manual_seed(0)
    b = NeuralBarrier(quad, hidden=(8,), activation="tanh")
    dt, kappa = 0.02, 2.0
    f = CBFQP(b, dt=dt, hold_factor=kappa)
    rng = np.random.default_rng(4)
    x = quad.sample_box(rng, 12)
    u_des = rng.uniform(quad.inputs.lo, quad.inputs.hi, size=(12, quad.m))
    res = f(x, u_des)
    # The mapped batch and one state at a time give the same coefficients.
    batch, single = f.sampled_data(x), f.sampled_data(x[3:4])
    for A, B in zip(batch, single):
        assert np.allclose(A[3], B[0], rtol=1e-12, atol=1e-12)
    accepted = res.mode != "infeasible"
    assert accepted.sum() >= 3 and quad.inputs.contains(res.u, tol=1e-7).all()
    eps = 1e-5
    for i in np.flatnonzero(accepted):
        xi, ui = x[i : i + 1], res.u[i : i + 1]

        def c_u(z, ui=ui):
            hh, lf, lg = lie_derivatives(b, z)  # torch path
            return float(lf[0] + lg[0] @ ui[0] + hh[0])

        rate = (c_u(rk4_step(quad, xi, ui, eps, 0.0)) - c_u(rk4_step(quad, xi, ui, -eps, 0.0))) / (2 * eps)
        c0 = c_u(xi)
        assert c0 >= -1e-6 and c0 + kappa * dt * rate >= -1e-5 * (1 + abs(rate)), (i, res.mode[i])


def two_input_filter_over(inputs=None):
    """A sampled-data CBF-QP over the planar quadrotor's two thrusts (or ``inputs``); the tests pass it their own psi."""
    import dataclasses

    import torch

    torch.manual_seed(0)
    quad = get_system("planar_quadrotor")
    if inputs is not None:
        quad = dataclasses.replace(quad, inputs=inputs)
    return CBFQP(NeuralBarrier(quad, hidden=(8,), activation="tanh"), dt=0.02)


@pytest.fixture(scope="module")
def two_input_filter():
    return two_input_filter_over()


def test_a_concave_tightening_is_solved_exactly(two_input_filter):
    """psi = r^2 - |u - u*|^2 (a disc inside U), c_u always met: the answer is u_ref projected onto the disc.

    Linearizing psi at the iterate over-estimates it everywhere outside the disc, so the sequential QPs alone stop on
    tangent lines where psi < 0, and no vertex of U is in the disc: only the convex-concave step finds the input.
    """
    f = two_input_filter
    hi = f.system.inputs.hi
    centre, r = 0.6 * hi, 0.05 * hi[0]
    A2, B2, C2 = r**2 - centre @ centre, 2 * centre, -np.eye(2)
    for u_ref in (np.zeros(2), hi.copy(), np.array([hi[0], 0.0]), centre + np.array([0.02, 0.0]) * hi[0]):
        u, mode = f._solve_sampled(10.0, np.zeros(2), A2, B2, C2, u_ref)
        d = u_ref - centre
        expected = u_ref if np.linalg.norm(d) <= r else centre + r * d / np.linalg.norm(d)
        assert mode == "nominal" and np.allclose(u, expected, atol=1e-6 * hi[0]), (u_ref, u, expected)


TRIANGLE = InputPolytope.from_halfspaces([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]], [0.0, 0.0, 4.76766])


@pytest.mark.parametrize("shape", ["box", "triangle"])
def test_indefinite_tightenings_against_a_grid_of_u(two_input_filter, shape):
    """Random indefinite psi and linear c_u over U = [0, mg]^2 (or the triangle below its diagonal), against the best
    of a 401 x 401 grid of U.

    Every accepted input meets both constraints exactly; where the grid holds an input meeting both with room, the
    filter finds one (measured: in all 184 such cases on the box, all 179 on the triangle; on the box the sequential
    QPs and vertices alone missed 5; the search is local, so the bound allows 1 %); where it reports none, its input
    is at least as good for min(c_u, psi) as the best vertex (the old rule) and as every grid point but a few.
    """
    f = two_input_filter if shape == "box" else two_input_filter_over(TRIANGLE)
    lo, hi = np.zeros(2), np.full(2, 4.76766)
    axis = np.linspace(0.0, 1.0, 401)
    G = np.stack(np.meshgrid(axis, axis), -1).reshape(-1, 2) * (hi - lo) + lo
    G = G[f.system.inputs.contains(G)]
    rng = np.random.default_rng(7)
    missed = feasible_cases = worse_than_grid = 0
    for _ in range(300):
        M = rng.normal(size=(2, 2))
        C2 = (M + M.T) / 2 * rng.uniform(0.1, 2.0)
        B2 = rng.normal(size=2) * 3
        A2, a, lg = rng.normal() * 5, rng.normal() * 3, rng.normal(size=2)
        u_ref = rng.uniform(lo, hi)  # for the triangle, half of them outside U
        u, mode = f._solve_sampled(a, lg, A2, B2, C2, u_ref)
        score = min(a + lg @ u, A2 + B2 @ u + u @ C2 @ u)
        grid = np.minimum(a + G @ lg, A2 + G @ B2 + np.einsum("ni,ij,nj->n", G, C2, G))
        assert f.system.inputs.contains(u[None, :], tol=1e-7)[0]
        if mode != "infeasible":
            assert score >= -1e-6 * (1 + abs(a) + abs(A2) + 25 * (np.abs(B2).sum() + np.abs(C2).sum()))
        if grid.max() >= 1e-2:
            feasible_cases += 1
            missed += mode == "infeasible"
        if mode == "infeasible":
            vertex = max(min(a + lg @ v, A2 + B2 @ v + v @ C2 @ v) for v in f.vertices)
            assert score >= vertex - 1e-9 * (1 + abs(vertex))
            worse_than_grid += score < grid.max() - 1e-3 * (1 + abs(grid.max()))
    assert feasible_cases > 100 and missed <= 0.01 * feasible_cases, (missed, feasible_cases)
    assert worse_than_grid <= 6, worse_than_grid  # measured: 2 on the box, 1 on the triangle (the old rule on the box: 52)


def test_the_qps_matrices_are_scipys_conversion_entry_for_entry():
    """dense_csc builds what sparse.csc_matrix(M) builds (zeros dropped, the same order), so the solves are the same."""
    import scipy.sparse as sp

    from pcbf_verify.filters.cbf_qp import dense_csc

    rng = np.random.default_rng(3)
    for _ in range(200):
        M = rng.normal(size=(int(rng.integers(1, 12)), int(rng.integers(1, 6))))
        M[rng.random(M.shape) < 0.4] = 0.0
        mine, theirs = dense_csc(M), sp.csc_matrix(M)
        assert mine.shape == theirs.shape
        for part in ("data", "indices", "indptr"):
            assert np.array_equal(getattr(mine, part), getattr(theirs, part))
