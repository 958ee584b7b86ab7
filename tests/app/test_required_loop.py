"""The learn-verify loop on a system with required states: a round counts as certified only with them inside C.

The checks are stood in for (every round "proved"), so what decides is the loop's own required-states proof
(certify.required) on the trained network.  The truth: (3, 2.5) lies in the double integrator's S but outside
its viability kernel, so training without the requirement (weight 0) leaves it out of C.
"""

from __future__ import annotations

from dataclasses import replace

from learner.train import TrainConfig
from pcbf_verify import get_system, load_model
from pcbf_verify.app.loop import LoopConfig, run_loop
from tests.app.test_pipeline import _fake_checks

POINT = (3.0, 2.5)
CFG = dict(iterations=250, init_iterations=80, final_iterations=40)


def _run(tmp_path, weight: float):
    system = replace(get_system("double_integrator"), required=((POINT, POINT),))
    checks = _fake_checks(iter([(True, 50.0)] * 4), [])
    out = tmp_path / f"w{weight}.pt"
    result = run_loop(system, TrainConfig(**CFG, required_weight=weight),
                      LoopConfig(rounds=1, fast_grid=10, starts=1, grow_rounds=0, grow_scales=()), out, verbose=False,
                      checks=checks)
    return result, load_model(out).payload["loop"]["rounds"]


def test_a_proved_round_without_its_required_state_is_not_certified(tmp_path):
    result, rows = _run(tmp_path, 0.0)
    assert not result.certified and result.rounds[0].required_in_C == 0.0
    assert rows[0]["required_in_C"] == 0.0 and rows[0]["certified"] is False


def test_with_the_requirement_trained_the_same_round_certifies(tmp_path):
    result, rows = _run(tmp_path, 1.0)
    assert result.certified and result.rounds[0].required_in_C == 1.0 and rows[0]["required_in_C"] == 1.0
