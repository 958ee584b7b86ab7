"""Training with required states (ControlAffineSystem.required): held inside C, and nothing else changes.

The truth: on the double integrator (|p|, |v| <= 5 roughly, |u| <= 1) the state (3, 2.5) lies in S but outside the
viability kernel p + v|v|/2 <= 5, so training without a requirement leaves it out of C (measured: h_theta -0.21
after 400 steps), and with it as a required state training must keep it inside C.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from learner.train import TrainConfig, Trainer
from pcbf_verify import get_system
from pcbf_verify.errors import InputError

POINT = np.array([[3.0, 2.5]])
SHORT = TrainConfig(iterations=250, init_iterations=80, final_iterations=40)


def _trainer(system, config=SHORT) -> Trainer:
    trainer = Trainer(system, config)
    trainer.say = None
    return trainer


def test_a_required_state_outside_the_kernel_is_kept_inside_c():
    base = get_system("double_integrator")
    assert not base.in_kernel(POINT)[0] and base.h_values(POINT)[0] > 0
    plain = _trainer(base)
    plain.run()
    assert plain.barrier.evaluate(POINT)["h_theta"][0] < 0
    held = _trainer(replace(base, required=((tuple(POINT[0]), tuple(POINT[0])),)))
    held.run()
    h_theta = held.barrier.evaluate(POINT)["h_theta"][0]
    assert h_theta >= 0 and held.required_fraction() == 1.0


def test_required_samples_do_not_move_the_training_of_anything_else():
    """With weight 0 the required states change no step: their samples come from their own generator."""
    base = get_system("double_integrator")
    config = replace(SHORT, iterations=30, init_iterations=10, final_iterations=5)
    a = _trainer(base, config)
    b = _trainer(replace(base, required=(((-1.0, -1.0), (1.0, 1.0)),)), replace(config, required_weight=0.0))
    assert a.required_term() is None and a.required_fraction() is None and b.required_term() is None
    a.run()
    b.run()
    for p, q in zip(a.barrier.mlp.parameters(), b.barrier.mlp.parameters()):
        assert torch.equal(p, q)


def test_a_required_state_outside_s_is_refused_with_one_line():
    system = replace(get_system("double_integrator"), required=(((5.5, 0.0), (5.5, 0.0)),))
    with pytest.raises(InputError, match="required state lies outside the safe set"):
        Trainer(system, SHORT)


@pytest.mark.parametrize("field, value", [("required_samples", 0), ("required_share", 1.0), ("required_share", -0.1),
                                          ("required_weight", float("nan")), ("required_weight", -1.0)])
def test_the_required_settings_are_checked(field, value):
    with pytest.raises(ValueError, match="required"):
        replace(TrainConfig(), **{field: value})
