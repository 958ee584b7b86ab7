"""The numpy snippet in docs/model-format.md rebuilds h_theta from a model file within 1e-12."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from pcbf_verify.barrier import NeuralBarrier
from pcbf_verify.checkpoint import REQUIRED_KEYS, model_payload, save_model
from pcbf_verify.systems import get_system

DOC = Path(__file__).resolve().parents[2] / "docs" / "model-format.md"


def doc_snippet() -> str:
    """The one python code block of the doc that defines h_theta."""
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    matching = [b for b in blocks if "def h_theta(" in b]
    assert len(matching) == 1, "docs/model-format.md must hold exactly one python block defining h_theta"
    return matching[0]


@pytest.fixture(scope="module")
def h_theta_from_doc():
    snippet = doc_snippet()
    assert 15 <= len(snippet.strip().splitlines()) <= 40
    # Standalone: the snippet imports nothing but numpy.
    imports = re.findall(r"^\s*(?:import|from)\s+(\w+)", snippet, flags=re.M)
    assert imports == ["numpy"], imports
    namespace: dict = {}
    exec(compile(snippet, str(DOC), "exec"), namespace)  # noqa: S102 - our own documentation
    return namespace["h_theta"]


def strong_barrier(system, activation: str, hidden, seed: int, output: str = "linear") -> NeuralBarrier:
    """A barrier with weights large enough that the network term and large softplus inputs matter."""
    torch.manual_seed(seed)
    barrier = NeuralBarrier(system, hidden=hidden, activation=activation)
    with torch.no_grad():
        for layer in barrier.mlp.layers:
            layer.weight.mul_(3.0)
            layer.bias.add_(torch.randn_like(layer.bias) * 4.0)
        # Two units always beyond 20, where PyTorch's softplus switches to the identity.
        barrier.mlp.layers[0].bias[:2] = 25.0
    if output == "linear":
        return barrier
    # The same weights under a softplus output, the last layer mapped so that its values on X span about
    # [-8, 12]: softplus is then neither 0 nor the identity there.
    y = barrier.network(torch.as_tensor(system.sample_box(np.random.default_rng(seed), 2000))).detach()
    out = NeuralBarrier(system, hidden=hidden, activation=activation, output="softplus")
    out.load_state_dict(barrier.state_dict())
    with torch.no_grad():
        last = out.mlp.layers[-1]
        k = 20.0 / float(y.max() - y.min() + 1e-12)
        last.weight.mul_(k)
        last.bias.copy_(last.bias * k - float(y.min()) * k - 8.0)
    return out


@pytest.mark.parametrize("output", ["linear", "softplus"])
@pytest.mark.parametrize("activation", ["tanh", "softplus", "silu"])
@pytest.mark.parametrize("name, hidden", [("double_integrator", (16, 16)), ("quadrotor", (32, 16, 8)), ("pendulum_lqr", (5,))])
def test_doc_snippet_reproduces_barrier(tmp_path, h_theta_from_doc, name, hidden, activation, output):
    system = get_system(name)
    barrier = strong_barrier(system, activation, hidden, seed=len(name), output=output)
    path = tmp_path / "model.pt"
    save_model(path, barrier, {"seed": 0}, {})
    model = torch.load(path, weights_only=True)  # exactly how the doc says to read it
    x = system.sample_box(np.random.default_rng(0), 400)
    expected = barrier.h(x)
    got = h_theta_from_doc(model, x, system.h_values(x))
    # 1e-12, relative where |h_theta| > 1 (these strong random networks reach |h_theta| ~ 1e3).
    assert np.all(np.abs(got - expected) <= 1e-12 * np.maximum(1.0, np.abs(expected)))
    # The network term is not negligible: the comparison tests the network, not just h.
    assert np.max(np.abs(expected - system.h_values(x))) > 1e-2


def test_doc_snippet_handles_periodic_states(h_theta_from_doc):
    from tests.helpers import periodic_pendulum

    system = periodic_pendulum()
    barrier = strong_barrier(system, "tanh", (8, 8), seed=3)
    model = model_payload(barrier, {}, {})
    assert model["architecture"]["periodic"] == [True, False]
    x = system.sample_box(np.random.default_rng(1), 300) * np.array([3.0, 1.0])  # angles beyond [-pi, pi]
    np.testing.assert_allclose(h_theta_from_doc(model, x, system.h_values(x)), barrier.h(x), rtol=0, atol=1e-12)


def test_doc_lists_every_key_the_file_holds():
    text = DOC.read_text()
    payload = model_payload(strong_barrier(get_system("double_integrator"), "tanh", (4,), 0), {}, {})
    for key in REQUIRED_KEYS:
        assert f"| `{key}` |" in text, f"top-level key {key!r} undocumented"
    for section in ("system", "architecture", "normalization", "alpha"):
        for key in payload[section]:
            assert f"| `{key}` |" in text, f"{section}.{key} undocumented"
    assert set(payload) == set(REQUIRED_KEYS)
    assert all(re.fullmatch(r"layers\.\d+\.(weight|bias)", k) for k in payload["state_dict"])
