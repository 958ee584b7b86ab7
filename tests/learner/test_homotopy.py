"""The homotopy on the input bounds: its schedule, the scaled vertices, and that no check ever sees them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learner.config import TrainConfig
from learner.losses import feasibility_terms
from learner.train import Trainer
from pcbf_verify.systems import get_system

SMALL = dict(iterations=40, init_iterations=10, final_iterations=5, samples=64, pool_size=2000, hidden=(8,))


def test_schedule_falls_geometrically_from_the_start_scale_to_one():
    trainer = Trainer(get_system("double_integrator"), TrainConfig(**SMALL, input_homotopy=4.0, homotopy_fraction=0.5))
    scales = []
    for step in range(40):
        trainer.step_count = step
        scales.append(trainer.input_scale())
    assert scales[0] == pytest.approx(4.0) and scales[10] == pytest.approx(2.0)  # halfway through the span of 20
    assert all(a > b for a, b in zip(scales[:20], scales[1:20])) and scales[20:] == [1.0] * 20
    trainer.step_count = 0
    V = trainer.barrier.vertices
    assert torch.allclose(trainer.training_vertices(), 4.0 * (V - V.mean(0)) + V.mean(0))
    off = Trainer(get_system("double_integrator"), TrainConfig(**SMALL))
    assert off.input_scale() == 1.0 and off.training_vertices() is None


def test_scaled_vertices_enter_the_feasibility_loss_only():
    # The scaled polytope contains U, so c can only grow; it keeps U's centre.
    trainer = Trainer(get_system("pendulum_lqr"), TrainConfig(**SMALL, input_homotopy=3.0))
    x, v = trainer.pool.subset(256, torch.Generator().manual_seed(0))
    plain = feasibility_terms(trainer.barrier, x, v, 0.0)[2]
    wide = feasibility_terms(trainer.barrier, x, v, 0.0, vertices=trainer.training_vertices())[2]
    assert torch.all(wide >= plain - 1e-12) and torch.any(wide > plain + 1e-9)  # more authority, never less
    centre = trainer.barrier.vertices.mean(0)
    assert torch.allclose(trainer.training_vertices().mean(0), centre)
    quad = Trainer(get_system("quadrotor"), TrainConfig(**SMALL, input_homotopy=2.0))  # thrust in [0, 2 m g]
    V, W = quad.barrier.vertices, quad.training_vertices()
    assert torch.allclose(W[:, 0].min(), -V[:, 0].max() / 2) and torch.allclose(W.mean(0), V.mean(0))


@pytest.mark.parametrize("name", ["double_integrator", "quadrotor"])
def test_training_with_the_homotopy_leaves_the_barrier_with_the_systems_vertices(name):
    system = get_system(name)
    trainer = Trainer(system, TrainConfig(**SMALL, input_homotopy=4.0))
    trainer.say = None
    barrier = trainer.run()
    assert np.array_equal(barrier.vertices.numpy(), np.asarray(system.inputs.vertices, dtype=float))
    x = system.lo + (system.hi - system.lo) * np.random.default_rng(0).random((50, system.n))
    ev = barrier.evaluate(x)  # what every check computes: the system's own U
    sv = barrier.system_values(x)
    c, _ = barrier.condition_torch(torch.as_tensor(x), sv)
    assert np.allclose(ev["c"], c.detach().numpy())


@pytest.mark.parametrize("bad", [dict(input_homotopy=0.5), dict(homotopy_fraction=0.0), dict(homotopy_fraction=1.5)])
def test_bad_homotopy_settings_are_rejected(bad):
    with pytest.raises(ValueError):
        TrainConfig(**bad)
