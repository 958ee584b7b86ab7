"""One definition, every form: each activation and the whole network agree across torch, numpy, CasADi,
the fast evaluator, the filters and the prover's enclosures, at random and extreme inputs.

The truth is mpmath (900 digits) of the function the model format defines (docs/model-format.md).
A false sound certificate came out of exactly one such gap: torch's softplus returns s above 20,
the prover enclosed log(1 + e^s).
"""

from __future__ import annotations

import casadi as ca
import mpmath
import numpy as np
import pytest
import torch

from certify.export import evaluate_export
from certify.grid import FastEvaluator
from certify.interval import barrier_bounds, network_bounds
from certify.run import CertifyOptions, certify_barrier
from pcbf_verify.barrier import NeuralBarrier
from pcbf_verify.errors import InputError
from pcbf_verify.filters.lie import LieEvaluator
from pcbf_verify.interval import Interval
from pcbf_verify.ops import ACTIVATIONS
from pcbf_verify.systems import get_system

mpmath.mp.dps = 40

# Random values and every branch point a form may have: 0, torch's softplus cut-off 20, exp's overflow near
# 709.78, the sigmoid's switch at 0, and |s| up to 1e3.
_RNG = np.random.default_rng(7)
POINTS = np.unique(
    np.concatenate(
        [
            _RNG.normal(0.0, 3.0, 300),
            _RNG.uniform(-1e3, 1e3, 300),
            [0.0, 5e-324, -5e-324, 1e-300, -1e-300, 1e-8, -1e-8],
            [b + d for b in (20.0, -20.0, 709.78, -709.78, 745.2, -745.2, 36.0, -36.0) for d in (-1e-9, 0.0, 1e-9)],
            np.nextafter(20.0, [0.0, 40.0]),
            [-1e3, 1e3, -1.2784645427610738, 2.399357280515548, -2.399357280515548],
        ]
    )
)


def _truth(name: str, s: float) -> tuple[mpmath.mpf, mpmath.mpf, mpmath.mpf]:
    """sigma, sigma', sigma'' at s, with enough digits (900) that no cancellation is left for |s| <= 1e3."""
    with mpmath.workdps(900):
        x = mpmath.mpf(s)
        if name == "tanh":
            t = mpmath.tanh(x)
            out = t, 1 - t * t, -2 * t * (1 - t * t)
        else:
            sig = 1 / (1 + mpmath.exp(-x))
            if name == "softplus":
                out = mpmath.log1p(mpmath.exp(x)), sig, sig * (1 - sig)
            else:
                out = x * sig, sig * (1 + x * (1 - sig)), sig * (1 - sig) * (2 + x * (1 - 2 * sig))
        return tuple(+v for v in out)


def _close(value: float, truth, rel: float = 1e-13, absolute: float = 1e-300) -> bool:
    return abs(mpmath.mpf(float(value)) - truth) <= rel * abs(truth) + absolute


def _enclosed(iv: Interval, k: int, truth) -> bool:
    return mpmath.mpf(float(iv.lo[k])) <= truth <= mpmath.mpf(float(iv.hi[k]))


@pytest.mark.parametrize("name", sorted(ACTIVATIONS))
def test_every_form_of_each_activation_computes_the_defined_function(name):
    act = ACTIVATIONS[name]
    s = POINTS
    st = torch.tensor(s, dtype=torch.float64, requires_grad=True)
    value_t = act.torch(st)
    (auto_d,) = torch.autograd.grad(value_t.sum(), st)
    z = ca.SX.sym("z")
    cas = ca.Function("a", [z], [act.casadi(z), ca.jacobian(act.casadi(z), z), ca.hessian(act.casadi(z), z)[0]])
    forms = {
        "torch": value_t.detach().numpy(),
        "numpy": act.numpy(s),
        "casadi": np.array([float(cas(v)[0]) for v in s]),
    }
    derivs = {
        "torch_derivative": act.torch_derivative(torch.tensor(s)).numpy(),
        "torch_derivative(value)": act.torch_derivative(torch.tensor(s), value_t.detach()).numpy(),
        "autograd": auto_d.numpy(),
        "numpy_derivative": act.numpy_derivative(s),
        "casadi": np.array([float(cas(v)[1]) for v in s]),
    }
    second = {"casadi": np.array([float(cas(v)[2]) for v in s])}
    boxes = act.interval(Interval(s, s), order=2)
    bad = []
    for k, v in enumerate(s):
        t0, t1, t2 = _truth(name, float(v))
        for form, values in forms.items():
            if not _close(values[k], t0):
                bad.append(f"{form} value at {v!r}: {values[k]!r} vs {mpmath.nstr(t0, 17)}")
        for form, values in derivs.items():
            # autograd at exactly 0 may take a one-sided branch of max(s, 0); the value there is still defined.
            if not _close(values[k], t1, rel=1e-12, absolute=1e-15):
                bad.append(f"{form} derivative at {v!r}: {values[k]!r} vs {mpmath.nstr(t1, 17)}")
        for form, values in second.items():
            if not _close(values[k], t2, rel=1e-9, absolute=1e-14):
                bad.append(f"{form} second derivative at {v!r}: {values[k]!r} vs {mpmath.nstr(t2, 17)}")
        for order, truth in enumerate((t0, t1, t2)):
            if not _enclosed(boxes[order], k, truth):
                bad.append(f"interval order {order} at {v!r}: [{boxes[order].lo[k]!r}, {boxes[order].hi[k]!r}] "
                           f"misses {mpmath.nstr(truth, 17)}")
    assert not bad, f"{len(bad)} disagreements, first: {bad[:5]}"


@pytest.mark.parametrize("name", sorted(ACTIVATIONS))
def test_interval_form_encloses_the_function_on_wide_boxes(name):
    """Boxes straddling every branch point: each sampled true value lies inside the enclosure."""
    act = ACTIVATIONS[name]
    rng = np.random.default_rng(11)
    centres = np.concatenate([rng.choice(POINTS, 200), rng.normal(0, 30, 100)])
    widths = 10.0 ** rng.uniform(-12, 2.5, len(centres))
    lo, hi = centres - widths, centres + widths
    boxes = act.interval(Interval(lo, hi), order=2)
    misses = []
    for k in range(len(lo)):
        for s in np.linspace(lo[k], hi[k], 7):
            for order, truth in enumerate(_truth(name, float(s))):
                if not _enclosed(boxes[order], k, truth):
                    misses.append((name, order, float(lo[k]), float(hi[k]), float(s)))
    assert not misses, misses[:5]


def _extreme_network(system, name: str, seed: int, output: str = "linear") -> NeuralBarrier:
    """A random network whose pre-activations reach |s| ~ 1e3 on X, with a small output so C is not empty."""
    torch.manual_seed(seed)
    barrier = NeuralBarrier(system, hidden=(8, 8), activation=name, output=output)
    with torch.no_grad():
        first = barrier.mlp.layers[0]
        first.weight.mul_(400.0)
        first.bias.copy_(torch.linspace(-30.0, 30.0, 8) + torch.tensor([20.0] * 8))
        barrier.mlp.layers[1].weight.mul_(3.0)
        barrier.mlp.layers[-1].weight.mul_(0.05)
        barrier.mlp.layers[-1].bias.zero_()
    return barrier


@pytest.mark.parametrize("output", ["linear", "softplus"])
@pytest.mark.parametrize("name", sorted(ACTIVATIONS))
def test_the_network_is_one_function_in_every_place(name, output):
    """torch (training and NeuralBarrier.evaluate), the fast evaluator (grid, statistical), the CasADi export (IPOPT),
    the filters (compiled CasADi and batched torch) and the prover's enclosures agree on value and gradient,
    for the plain output layer and the softplus one."""
    system = get_system("double_integrator")
    barrier = _extreme_network(system, name, seed=3, output=output)
    rng = np.random.default_rng(5)
    x = system.lo + (system.hi - system.lo) * rng.random((60, system.n))
    ev = barrier.evaluate(x)
    xt = torch.tensor(x, dtype=torch.float64, requires_grad=True)
    h_auto = torch.as_tensor(system.h_values(x)) - barrier.delta(xt)
    sv = barrier.system_values(x)
    h_t, grad_t = barrier.h_and_grad(torch.tensor(x), sv)
    (grad_auto,) = torch.autograd.grad(barrier.delta(xt).sum(), xt)
    grad_auto = sv["grad_h"].numpy() - grad_auto.numpy()
    fast = FastEvaluator(barrier).evaluate(x)
    on_c = FastEvaluator(barrier).evaluate_on_c(x)  # the grid's and the statistical check's compacted path
    exp = evaluate_export(barrier, x)
    lie_small = LieEvaluator(barrier, small=100)(x)
    lie_batch = LieEvaluator(barrier, small=0)(x)
    scale = 1e-10 * (1 + np.abs(ev["h_theta"]))
    for other in (h_auto.detach().numpy(), h_t.numpy(), fast["h_theta"], exp["h_theta"], lie_small[0], lie_batch[0]):
        np.testing.assert_array_less(np.abs(other - ev["h_theta"]), scale)
    gscale = 1e-9 * (1 + np.abs(grad_t.numpy()))
    for other in (grad_auto, fast["grad"], exp["grad"]):
        np.testing.assert_array_less(np.abs(other - grad_t.numpy()), gscale)
    np.testing.assert_allclose(fast["c_v"], ev["c_v"], rtol=1e-9, atol=1e-9)
    h_pos = ev["h"] >= 0  # the compacted path leaves h_theta NaN where h < 0, and c NaN outside C
    np.testing.assert_allclose(on_c["h_theta"][h_pos], ev["h_theta"][h_pos], rtol=1e-10, atol=1e-10)
    in_c = ev["h_theta"] >= 0
    assert in_c.any()
    np.testing.assert_allclose(on_c["c"][in_c], ev["c"][in_c], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(exp["c_v"], ev["c_v"], rtol=1e-9, atol=1e-9)
    # Degenerate boxes: the enclosures contain the float values (which sit within rounding of the real ones).
    net = network_bounds(barrier, x, x, order=1)
    y = barrier.network(torch.tensor(x)).detach().numpy()
    tol = 1e-12 * (1 + np.abs(y))
    assert np.all(net[0].lo <= y + tol) and np.all(y - tol <= net[0].hi)
    bb = barrier_bounds(barrier, x, x, mean_value=False)
    htol = 1e-10 * (1 + np.abs(ev["h_theta"]))
    assert np.all(bb.h_theta.lo <= ev["h_theta"] + htol) and np.all(ev["h_theta"] - htol <= bb.h_theta.hi)


def _softplus_sliver(system) -> NeuralBarrier:
    """The attack of issue 10: one softplus neuron at s = 20 + 6.4e-10 (x~_1 - 0.04), output 1e11 (sigma(s) - 20)."""
    barrier = NeuralBarrier(system, hidden=(1,), activation="softplus")
    with torch.no_grad():
        first, last = barrier.mlp.layers
        first.weight.copy_(torch.tensor([[6.4e-10, 0.0]]))
        first.bias.copy_(torch.tensor([20.0 - 6.4e-10 * 0.04]))
        last.weight.copy_(torch.tensor([[1e11]]))
        last.bias.copy_(torch.tensor([-20.0 * 1e11]))
    return barrier


def test_softplus_above_20_is_the_same_function_for_torch_and_the_prover():
    """torch's softplus returned s above 20, which made C a sliver the prover could not see (a false sound
    certificate). Now every form computes log(1 + e^s): at the attack's point C holds nothing, in torch too."""
    system = get_system("double_integrator")
    barrier = _softplus_sliver(system)
    x = np.array([[0.293, 3.4]])
    ev = barrier.evaluate(x)
    bb = barrier_bounds(barrier, x, x)
    assert ev["h_theta"][0] < 0  # with torch's cut-off this was +8.4e-4 (and c = -40.8)
    assert bb.h_theta.lo[0] <= ev["h_theta"][0] <= bb.h_theta.hi[0]
    assert abs(FastEvaluator(barrier).evaluate(x)["h_theta"][0] - ev["h_theta"][0]) < 1e-6 * abs(ev["h_theta"][0])


def test_the_softplus_sliver_is_never_certified_with_exit_0():
    """End to end: the attack model must not come out certified, exit 0 (its C is empty under the defined function)."""
    system = get_system("double_integrator")
    cert = certify_barrier(_softplus_sliver(system), CertifyOptions(grid=200, starts=10, proof_max_seconds=20))
    assert not (cert.verdict == "certified" and cert.exit_code == 0), (cert.verdict, cert.level, cert.exit_code)


@pytest.mark.parametrize("kind", ["analytic", "neural"])
def test_a_barrier_with_a_kink_is_refused(kind):
    """min, max and |.| in h_theta: the condition on grad h_theta says nothing across a kink, so no verdict."""
    from dataclasses import replace

    from pcbf_verify.barrier import AnalyticBarrier

    base = get_system("double_integrator")
    x = base.x
    kinked = ca.fmin(25 - x[0] ** 2, 25 - x[1] ** 2)
    if kind == "analytic":
        # Its gradient holds comparisons, which no evaluator of the project runs: refused when built.
        with pytest.raises(ValueError, match="not supported"):
            AnalyticBarrier(base, kinked)
        return
    barrier = NeuralBarrier(replace(base, h=kinked), hidden=(4,))
    assert not barrier.smooth()
    with pytest.raises(InputError, match="C\\^1"):
        certify_barrier(barrier, CertifyOptions(grid=50, starts=2))
