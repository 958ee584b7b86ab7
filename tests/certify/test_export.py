"""CasADi export parity with torch autograd: value, gradient and vertex conditions to 1e-9."""

from __future__ import annotations

import zlib

import casadi as ca
import numpy as np
import pytest
import torch

from certify.export import (
    barrier_expressions,
    barrier_function,
    barrier_parameters,
    evaluate_export,
    flatten_weights,
    structure_key,
)
from pcbf_verify import NeuralBarrier, get_system
from pcbf_verify.barrier import AnalyticBarrier
from tests.helpers import periodic_pendulum

TOL = 1e-9


def _torch_truth(barrier: NeuralBarrier, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """h_theta, its gradient by torch autograd of MLP^2, and c_v from them (independent of the barrier's own path)."""
    ev = barrier.system.evaluate(x)
    xt = torch.as_tensor(x, dtype=torch.float64).requires_grad_(True)
    delta = barrier.delta(xt)
    (grad_delta,) = torch.autograd.grad(delta.sum(), xt)
    h_theta = ev["h"] - delta.detach().numpy()
    grad = ev["grad_h"] - grad_delta.numpy()
    lf = np.einsum("ni,ni->n", grad, ev["f"])
    lg = np.einsum("ni,nim->nm", grad, ev["g"])
    cv = lf[:, None] + lg @ barrier.system.inputs.vertices.T + barrier.alpha.gamma * h_theta[:, None]
    return h_theta, grad, cv


def _random_barrier(system, activation: str, seed: int, hidden=(16, 16), output: str = "linear") -> NeuralBarrier:
    torch.manual_seed(seed)
    barrier = NeuralBarrier(system, hidden=hidden, activation=activation, output=output)
    with torch.no_grad():  # larger weights than the default init, so the network is far from linear
        for layer in barrier.mlp.layers:
            layer.weight.mul_(2.0)
            layer.bias.normal_(0.0, 0.5)
    return barrier


def _periodic_pendulum():
    """A pendulum with theta periodic (h through cos theta), so the network sees sin and cos of it."""
    return periodic_pendulum()


SYSTEMS = ["double_integrator", "inverted_pendulum", "pendulum_lqr", "quadrotor", "periodic_pendulum"]


def _system(name):
    return _periodic_pendulum() if name == "periodic_pendulum" else get_system(name)


@pytest.mark.parametrize("activation", ["tanh", "softplus", "silu"])
@pytest.mark.parametrize("name", SYSTEMS)
def test_export_matches_torch_autograd(name, activation):
    system = _system(name)
    barrier = _random_barrier(system, activation, seed=zlib.crc32(f"{name}{activation}".encode()) % 1000)
    x = system.sample_box(np.random.default_rng(1), 40)
    h_ref, g_ref, cv_ref = _torch_truth(barrier, x)
    out = evaluate_export(barrier, x)
    assert np.abs(out["h_theta"] - h_ref).max() < TOL
    assert np.abs(out["grad"] - g_ref).max() < TOL * max(1.0, np.abs(g_ref).max())
    assert out["c_v"].shape == (40, len(system.inputs.vertices))
    assert np.abs(out["c_v"] - cv_ref).max() < TOL * max(1.0, np.abs(cv_ref).max())
    np.testing.assert_allclose(out["c"], barrier.evaluate(x)["c"], rtol=0, atol=TOL * max(1.0, np.abs(cv_ref).max()))


def test_periodic_features_are_sin_cos():
    system = _periodic_pendulum()
    barrier = _random_barrier(system, "tanh", seed=3)
    assert barrier.in_features == 3
    x = system.sample_box(np.random.default_rng(2), 10)
    shifted = x.copy()
    shifted[:, 0] += 2 * np.pi  # the network is 2 pi periodic in theta; h is not, so compare the network part
    net = ca.Function("net", [barrier.system.x], [barrier.network_casadi()])
    a = np.array(net.map(10)(x.T)).ravel()
    b = np.array(net.map(10)(shifted.T)).ravel()
    assert np.abs(a - b).max() < 1e-12
    with torch.no_grad():
        ref = barrier.network(torch.as_tensor(x)).numpy()
    assert np.abs(a - ref).max() < TOL


@pytest.mark.parametrize("output", ["linear", "softplus"])
@pytest.mark.parametrize("activation", ["tanh", "softplus", "silu"])
def test_parametric_export_takes_new_weights(activation, output):
    """IPOPT's parametric export (weights as parameters, one solver per structure) is torch's function, and the
    output layer is part of the structure: a solver built for one is never reused for the other."""
    system = get_system("double_integrator")
    b1 = _random_barrier(system, activation, seed=5, output=output)
    b2 = _random_barrier(system, activation, seed=6, output=output)
    assert structure_key(b1) == structure_key(b2)
    other = _random_barrier(system, activation, seed=5, output="softplus" if output == "linear" else "linear")
    assert structure_key(other) != structure_key(b1)
    ex = barrier_expressions(b1, parametric=True)
    fn = ex.function()
    x = system.sample_box(np.random.default_rng(3), 25)
    for barrier in (b1, b2):
        p = barrier_parameters(barrier)
        assert p.size == ex.p.numel()
        h, g, cv = fn.map(25)(x.T, np.repeat(p[:, None], 25, axis=1))
        h_ref, g_ref, cv_ref = _torch_truth(barrier, x)
        assert np.abs(np.array(h).ravel() - h_ref).max() < TOL
        assert np.abs(np.array(g).T - g_ref).max() < TOL
        assert np.abs(np.array(cv).T - cv_ref).max() < TOL


def test_flatten_order_matches_casadi_reshape():
    W = np.arange(6.0).reshape(2, 3)
    b = np.array([10.0, 11.0])
    flat = flatten_weights([(W, b)])
    assert np.array_equal(np.array(ca.reshape(ca.DM(flat[:6]), 2, 3)), W)
    assert np.array_equal(flat[6:], b)


def test_softplus_export_does_not_overflow():
    system = get_system("double_integrator")
    barrier = _random_barrier(system, "softplus", seed=7)
    with torch.no_grad():
        barrier.mlp.layers[0].weight.mul_(2000.0)  # pre-activations of order 1e3: exp(1e3) overflows
    x = system.sample_box(np.random.default_rng(4), 30)
    out = evaluate_export(barrier, x)
    h_ref, g_ref, _ = _torch_truth(barrier, x)
    assert np.all(np.isfinite(out["h_theta"])) and np.all(np.isfinite(out["grad"]))
    # torch's softplus returns z itself above 20 (an error below 2e-9 per unit), hence the relative tolerance
    np.testing.assert_allclose(out["h_theta"], h_ref, rtol=1e-7, atol=1e-7 * np.abs(h_ref).max())
    hess = ca.Function("H", [barrier_expressions(barrier).x], [ca.hessian(barrier_expressions(barrier).h_theta, system.x)[0]])
    assert np.all(np.isfinite(np.array(hess(x[0]))))


def test_analytic_export_matches_its_own_evaluation():
    system = get_system("pendulum_lqr")
    x = system.x
    barrier = AnalyticBarrier(system, 0.09 - x[0] ** 2 - 0.05 * x[1] ** 2 + 0.1 * ca.sin(x[0]) * x[1])
    pts = system.sample_box(np.random.default_rng(5), 50)
    out = evaluate_export(barrier, pts)
    ref = barrier.evaluate(pts)
    assert np.abs(out["h_theta"] - ref["h_theta"]).max() < 1e-12
    assert np.abs(out["c_v"] - ref["c_v"]).max() < 1e-12
    # The gradient against the closed form of d/dx of the expression.
    th, w = pts[:, 0], pts[:, 1]
    grad = np.stack([-2 * th + 0.1 * np.cos(th) * w, -0.1 * w + 0.1 * np.sin(th)], axis=1)
    assert np.abs(out["grad"] - grad).max() < 1e-12
    assert structure_key(barrier) is None
    assert barrier_function(barrier).n_in() == 1
