"""The committed triple integrator report (reports/triple_integrator/): a sound certificate of a learned 3-state set.

Checked against the model file independently of the prover: the condition at points of C from torch's autograd
(every vertex of U, the system's f and g in float64), uniform in X and just inside the boundary of C, where
violations live; and C inside S by the system's own indicator.
"""

from pathlib import Path

import numpy as np

from pcbf_verify.checkpoint import load_model
from tests.helpers import assert_sound_committed_report, condition_by_autograd, points_of_c_and_its_boundary

REPORT = Path(__file__).resolve().parents[2] / "reports" / "triple_integrator"
SYSTEM = "examples.user_systems:triple_integrator"


def test_the_committed_triple_integrator_report_is_a_sound_certificate():
    assert_sound_committed_report(REPORT)
    barrier = load_model(REPORT / "model.pt", system=SYSTEM).barrier
    system = barrier.system
    assert system.n == 3 and system.name == "triple_integrator"
    points = points_of_c_and_its_boundary(barrier, 200_000)
    assert len(points) > 50_000 and np.all(system.true_safe(points))
    h_theta, c = condition_by_autograd(barrier, points)
    assert np.all(h_theta >= -1e-12)
    assert c.min() >= 0, c.min()
