"""The loop's fine-tune stops once it has fixed its counterexamples, and only when going on would cost C."""

import numpy as np
import pytest
import torch

from learner.train import TrainConfig, Trainer
from pcbf_verify import get_system
from pcbf_verify.app.loop import LoopConfig, _fine_tune


class _Scripted:
    """A trainer stand-in: the cloud is fixed from step ``fixed_from`` on; C's share of S follows ``share(step)``."""

    margin = 0.01

    def __init__(self, fixed_from: int, share, violating_until: int = 0):
        self.steps, self.fixed_from, self.share, self.violating_until = 0, fixed_from, share, violating_until
        self.barrier = self
        self.hard_x = torch.zeros((CLOUD, 2), dtype=torch.float64)
        self.hard_values = {"h": torch.ones(CLOUD, dtype=torch.float64)}

    def condition_torch(self, points, values):
        c = torch.full((len(points),), 0.02 if self.steps >= self.fixed_from else -0.1, dtype=torch.float64)
        return c, torch.ones(len(points), dtype=torch.float64)

    def quality(self):
        return self.share(self.steps), 0.0

    def step(self, phase):
        assert phase == "feasibility"
        self.steps += 1
        return {"volume_fraction": self.share(self.steps), "loss_vol": 0.0, "loss_feas": 0.0,
                "violation_fraction": 0.01 if self.steps <= self.violating_until else 0.0}


CLOUD = 5  # the hard set's last points: this round's
LOOP = LoopConfig(finetune_iterations=300, finetune_check_every=25, finetune_min_iterations=50)


def test_a_shrinking_fine_tune_stops_at_the_first_check_after_its_cloud_is_fixed():
    trainer = _Scripted(fixed_from=60, share=lambda k: 0.6 - 1e-4 * k)
    assert _fine_tune(trainer, LOOP, CLOUD, False, "") == 75 == trainer.steps


def test_it_never_stops_before_the_minimum_or_while_samples_violate():
    trainer = _Scripted(fixed_from=0, share=lambda k: 0.6 - 1e-4 * k)
    assert _fine_tune(trainer, LOOP, CLOUD, False, "") == 50
    trainer = _Scripted(fixed_from=0, share=lambda k: 0.6 - 1e-4 * k, violating_until=110)
    assert _fine_tune(trainer, LOOP, CLOUD, False, "") == 150  # 25 clean steps after step 110, at a check


def test_a_fine_tune_that_grows_c_or_leaves_its_cloud_violating_runs_to_its_end():
    assert _fine_tune(_Scripted(fixed_from=0, share=lambda k: 0.6 + 1e-4 * k), LOOP, CLOUD, False, "") == 300
    assert _fine_tune(_Scripted(fixed_from=10**6, share=lambda k: 0.6 - 1e-4 * k), LOOP, CLOUD, False, "") == 300


def test_checks_off_run_every_step():
    trainer = Trainer(get_system("double_integrator"), TrainConfig(samples=64, pool_size=500, hidden=(8,)))
    steps = _fine_tune(trainer, LoopConfig(finetune_iterations=7, finetune_check_every=0), 0, False, "")
    assert steps == 7 == trainer.step_count


def test_a_real_fine_tune_reports_its_steps_and_fixes_what_it_stopped_on():
    system = get_system("double_integrator")
    trainer = Trainer(system, TrainConfig(samples=256, pool_size=4000, hidden=(8,), seed=1))
    trainer.say = None
    cloud = np.array([[4.5, 2.5], [4.0, 2.9]])  # high speed toward the wall: violating for the untrained network
    trainer.add_hard_points(cloud)
    loop = LoopConfig(finetune_iterations=200, finetune_check_every=10, finetune_min_iterations=10)
    before = trainer.quality()[0]
    steps = _fine_tune(trainer, loop, len(cloud), False, "")
    assert 10 <= steps < 200 and trainer.step_count == steps  # an untrained network sheds C fast: it stops early
    c, h_theta = trainer.barrier.condition_torch(torch.as_tensor(cloud), trainer.hard_values)
    assert bool(torch.all((c >= trainer.margin) | (h_theta < 0))) and trainer.quality()[0] < before


@pytest.mark.parametrize("field", ["finetune_check_every", "finetune_min_iterations"])
def test_loop_config_refuses_bad_check_settings(field):
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match=field):
            LoopConfig(**{field: bad})
