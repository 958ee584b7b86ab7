"""The Dubins car of the catalog, and the learner's collapse detection (no full training run here)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from learner.train import TrainConfig, Trainer
from pcbf_verify.errors import InputError
from pcbf_verify.systems import CATALOG, get_system


@pytest.fixture(scope="module")
def car():
    return get_system("dubins_car")


def test_builds_with_the_documented_parameters(car):
    assert "dubins_car" in CATALOG
    assert car.n == 3 and car.m == 1
    assert car.params["speed"] == 1.0 and car.params["u_max"] == 1.0 and car.params["radius"] == 0.5
    assert car.periodic == (False, False, True)
    assert np.allclose(car.lo, [-0.25, -0.25, -math.pi]) and np.allclose(car.hi, [4.25, 4.25, math.pi])
    assert car.inputs.is_box and np.allclose(car.inputs.vertices.ravel()[np.argsort(car.inputs.vertices.ravel())], [-1, 1])
    x = np.array([[1.0, 3.0, 0.3], [2.0, 2.0, -2.0]])
    ev = car.evaluate(x)
    assert np.allclose(ev["f"][:, :2], np.stack([np.cos(x[:, 2]), np.sin(x[:, 2])], axis=1))
    assert np.allclose(ev["f"][:, 2], 0) and np.allclose(ev["g"].reshape(2, -1), [[0, 0, 1]] * 2)


def test_theta_is_periodic(car):
    rng = np.random.default_rng(0)
    x = car.sample_box(rng, 500)
    shifted = x.copy()
    shifted[:, 2] += 2 * math.pi
    a, b = car.evaluate(x), car.evaluate(shifted)
    for key in ("f", "g", "h"):
        assert np.allclose(a[key], b[key], atol=1e-12)
    assert car.hi[2] - car.lo[2] == pytest.approx(2 * math.pi)


def test_h_is_negative_on_the_x_and_y_faces(car):
    t = np.linspace(0, 1, 201)
    lo, hi = car.lo, car.hi
    for axis in (0, 1):
        for face in (lo[axis], hi[axis]):
            other = 1 - axis
            a, th = np.meshgrid(lo[other] + (hi[other] - lo[other]) * t, -math.pi + 2 * math.pi * t[::10])
            x = np.zeros((a.size, 3))
            x[:, axis], x[:, other], x[:, 2] = face, a.ravel(), th.ravel()
            assert car.h_values(x).max() < -0.05


def test_the_disc_lies_outside_the_safe_superlevel_set(car):
    rng = np.random.default_rng(1)
    r = 0.5 * np.sqrt(rng.random(20_000))
    phi = 2 * math.pi * rng.random(20_000)
    x = np.stack([2.0 + r * np.cos(phi), 1.0 + r * np.sin(phi), math.pi * (2 * rng.random(20_000) - 1)], axis=1)
    assert car.h_values(x).max() < 0
    sample = car.sample_box(rng, 100_000)
    inside = car.h_values(sample) >= 0
    assert inside.mean() > 0.7  # {h >= 0} is most of S (the arena minus the disc) ...
    assert car.in_true_safe_set(sample[inside]).all()  # ... and inside it
    lo, hi = car.safe_set_bounds()
    assert np.all(sample[inside] >= lo) and np.all(sample[inside] <= hi)


def test_bad_parameters_are_refused():
    with pytest.raises(InputError, match="positive"):
        get_system("dubins_car", {"radius": -1.0})


SMALL = dict(iterations=60, init_iterations=20, final_iterations=10, samples=256, pool_size=4000, hidden=(8, 8),
             log_every=5, collapse_steps=5)


def test_a_small_c_is_a_collapse_restarted_with_lower_lr_and_feasibility_weight(car):
    """C at 2 % of S (small, not empty) fires the detection; the restart and its remedy are recorded and said."""
    said = []
    trainer = Trainer(car, TrainConfig(**SMALL, collapse_restarts=2))
    trainer.say = said.append
    real_step = trainer.step
    trainer.step = lambda phase: {**real_step(phase), "volume_fraction": 0.02}  # a shrunken C, never exactly empty
    trainer.run()
    config = trainer.config
    lr = config.lr * config.restart_lr_factor
    assert trainer.history.restarts == [[5, pytest.approx(lr)], [5, pytest.approx(lr * config.restart_lr_factor)]]
    # The ladder: the first restart lowers lr only, the second lambda_feas too.
    assert trainer.lambda_feas == pytest.approx(config.lambda_feas * config.restart_feas_factor)
    assert trainer.adapted()["lambda_feas"] == trainer.lambda_feas and config.lambda_feas == TrainConfig().lambda_feas
    kinds = [c["kind"] for c in trainer.history.collapses]
    assert kinds == ["collapse", "collapse", "unresolved"]  # two restarts, then: still small, no restart left
    first, second, last = trainer.history.collapses
    assert first["step"] == 5 and first["volume_fraction"] == pytest.approx(0.02)
    assert "lambda_feas" not in first["remedy"] and "lambda_feas 10 -> 1" in second["remedy"]
    assert "2.0 % of S" in said[0] and "restart 1 of 2" in said[0] and "restart 2 of 2" in said[1]
    assert "Try" in last["message"] and said[2].endswith(last["message"])
    assert trainer.history.to_dict()["collapses"] == trainer.history.collapses  # what the model file stores


def test_no_collapse_event_while_c_stays_large(car):
    trainer = Trainer(car, TrainConfig(**SMALL))
    trainer.say = None
    real_step = trainer.step
    trainer.step = lambda phase: {**real_step(phase), "volume_fraction": 0.5}
    trainer.run()
    assert trainer.history.restarts == [] and trainer.history.collapses == []
    assert trainer.lambda_feas == trainer.config.lambda_feas


def test_a_fine_tune_that_keeps_shrinking_c_raises_the_volume_weight(car):
    """The loop's fine-tunes (steps after add_hard_points) are watched: shrinking C is reported and remedied."""
    said = []
    trainer = Trainer(car, TrainConfig(**SMALL))
    trainer.say = said.append
    trainer.run()
    fractions = iter(np.linspace(0.6, 0.2, 30).tolist() * 2)
    real_losses = trainer.losses

    def shrinking_losses(phase="pareto"):
        loss_vol, loss_feas, stats = real_losses(phase)
        return loss_vol, loss_feas, {**stats, "volume_fraction": next(fractions)}

    trainer.losses = shrinking_losses
    weight = trainer.final_volume_weight
    for _ in range(2):  # two fine-tunes as the loop runs them: counterexamples, then feasibility-first steps
        trainer.add_hard_points(np.array([[1.0, 3.0, 0.0]]))
        for _ in range(30):
            trainer.step("feasibility")
    trainer.add_hard_points(np.zeros((0, 3)))  # the next round: the second fine-tune is judged
    shrinks = [c for c in trainer.history.collapses if c["kind"] == "shrink"]
    assert len(shrinks) == 2
    assert trainer.final_volume_weight == pytest.approx(weight * trainer.config.shrink_volume_boost**2)
    assert trainer.adapted()["final_volume_weight"] == trainer.final_volume_weight
    assert "shrank C from" in said[0] and "volume weight" in said[0]
