"""The committed triple integrator report (reports/triple_integrator/): a sound certificate of a learned 3-state set.

Checked against the model file independently of the prover: the condition at points of C from torch's autograd
(every vertex of U, the system's f and g in float64), uniform in X and just inside the boundary of C, where
violations live; and C inside S by the system's own indicator.
"""

import hashlib
import json
from pathlib import Path

import numpy as np
import torch

from certify.certificate import certificate_errors
from pcbf_verify.checkpoint import load_model

REPORT = Path(__file__).resolve().parents[2] / "reports" / "triple_integrator"
SYSTEM = "examples.user_systems:triple_integrator"


def test_the_committed_triple_integrator_report_is_a_sound_certificate():
    cert = json.loads((REPORT / "certificate.json").read_text())
    assert certificate_errors(cert) == []
    assert (cert["verdict"], cert["level"], cert["exit_code"]) == ("certified", "sound", 0)
    assert cert["model"]["sha256"] == hashlib.sha256((REPORT / "model.pt").read_bytes()).hexdigest()
    checks = {c["name"]: c for c in cert["checks"]}
    assert checks["proof"]["status"] == "passed" and checks["proof"]["figures"]["undecided_boxes"] == 0
    assert checks["edge"]["status"] == "passed"
    barrier = load_model(REPORT / "model.pt", system=SYSTEM).barrier
    system = barrier.system
    assert system.n == 3 and system.name == "triple_integrator"
    rng = np.random.default_rng(0)
    x = system.lo + (system.hi - system.lo) * rng.random((200_000, 3))
    ev = barrier.evaluate(x)
    inside = x[ev["h_theta"] >= 0]
    # Just inside the boundary of C: bisect h_theta along segments from points of C to points outside it.
    outside = x[ev["h_theta"] < 0][:4000]
    a, b = inside[:4000], outside[: min(4000, len(inside))]
    a = a[: len(b)]
    for _ in range(40):
        mid = 0.5 * (a + b)
        in_c = barrier.evaluate(mid)["h_theta"] >= 0
        a, b = np.where(in_c[:, None], mid, a), np.where(in_c[:, None], b, mid)
    points = np.concatenate([inside, a])
    assert len(points) > 50_000 and np.all(system.true_safe(points))
    xt = torch.tensor(points, dtype=torch.float64, requires_grad=True)
    y = barrier.network(xt)  # MLP(x) by torch's forward pass; its gradient by autograd
    (grad_square,) = torch.autograd.grad((y * y).sum(), xt)
    sv = system.evaluate(points)
    h_theta = sv["h"] - y.detach().numpy() ** 2
    grad = sv["grad_h"] - grad_square.numpy()
    assert np.all(h_theta >= -1e-12)
    xdot = sv["f"][:, None, :] + np.einsum("nim,vm->nvi", sv["g"], system.inputs.vertices)
    c = np.max(np.einsum("ni,nvi->nv", grad, xdot), axis=1) + barrier.alpha.gamma * h_theta
    assert c.min() >= 0, c.min()
