"""The committed quadrotor report: a valid certificate whose refutation holds up when re-evaluated independently.

The counterexamples are re-evaluated from the committed model file with torch autograd (not the CasADi
export the checks searched with): each must lie in C and violate the condition there.
"""

import json
from pathlib import Path

import numpy as np

from certify.certificate import certificate_errors
from pcbf_verify.checkpoint import load_model

REPORT = Path(__file__).resolve().parents[2] / "reports" / "quadrotor"


def test_the_committed_quadrotor_report_is_a_valid_refutation():
    cert = json.loads((REPORT / "certificate.json").read_text())
    assert certificate_errors(cert) == []
    assert cert["verdict"] == "refuted" and cert["exit_code"] == 1
    barrier = load_model(REPORT / "model.pt").barrier
    assert barrier.system.name == "quadrotor" and barrier.system.n == 12
    points = np.array([c["x"] for c in cert["counterexamples"]])
    ev = barrier.evaluate(points)
    assert len(points) > 0 and np.all(ev["h_theta"] >= -1e-9) and np.all(ev["c"] < 0)
    np.testing.assert_allclose(ev["c"], [c["c"] for c in cert["counterexamples"]], rtol=1e-6, atol=1e-9)
    for name in ("appendix.md", "appendix.pdf", "junit.xml", "figures/sets.png", "figures/loop.png"):
        assert (REPORT / name).stat().st_size > 0, name
