"""The violation search inside training (learner.attack): where its points go, and when it enters the loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learner.attack import ViolationSearch
from learner.config import TrainConfig
from learner.train import Trainer, make_barrier
from pcbf_verify.app import train_cmd
from pcbf_verify.systems import get_system

SMALL = dict(iterations=40, init_iterations=10, final_iterations=5, samples=64, pool_size=2000, hidden=(8,))


def _search(system, size=256, refresh=0.0, seed=0, scale=0.02):
    return ViolationSearch(system, size, trials=2, scale=scale, refresh=refresh, rng=np.random.default_rng(seed))


def test_off_by_default_and_the_trainer_holds_no_search():
    assert TrainConfig().attack_points == 0
    assert Trainer(get_system("double_integrator"), TrainConfig(**SMALL)).attack is None


def test_points_stay_in_x_and_periodic_states_wrap():
    system = get_system("dubins_car")
    barrier = make_barrier(system, TrainConfig(**SMALL))
    rng = np.random.default_rng(1)
    start = system.lo + (system.hi - system.lo) * rng.random((500, system.n))
    search = _search(system, size=200, scale=0.4)  # large moves: many leave the box and cross the heading's seam
    for _ in range(5):
        x, values = search.step(barrier, start)
        x = x.numpy()
        assert np.all(x >= system.lo) and np.all(x[:, :2] <= system.hi[:2]) and np.all(x[:, 2] < system.hi[2])
        # The values handed to the loss are the system's own at the returned points (an independent evaluation).
        fresh = system.evaluate(x)
        for key, value in fresh.items():
            np.testing.assert_allclose(values[key].numpy(), value, rtol=0, atol=1e-12)
    assert system.periodic[2] and not system.periodic[0]


def test_without_redraws_no_point_gets_worse_and_the_search_finds_violations():
    # C = S at the start (MLP ~ 0): the double integrator violates where it moves out of its box too fast. A fixed
    # barrier, no redraws: each point keeps the best of itself and its moves, so its c never rises, and after a few
    # dozen steps far more of the points violate than of uniform samples.
    system = get_system("double_integrator")
    barrier = make_barrier(system, TrainConfig(**SMALL))
    rng = np.random.default_rng(2)
    lo, hi = system.safe_set_bounds()
    pool = lo + (hi - lo) * rng.random((20_000, system.n))
    pool = pool[system.h_values(pool) >= 0]
    uniform = barrier.evaluate(pool)
    in_c = uniform["h_theta"] >= 0
    uniform_share = float(np.mean(uniform["c"][in_c] < 0))
    search = _search(system, size=400)
    previous = None
    for _ in range(40):
        x, _ = search.step(barrier, pool)
        ev = barrier.evaluate(x.numpy())
        score = np.where(ev["h_theta"] >= 0, ev["c"], np.inf)
        if previous is not None:
            assert np.all(score <= previous + 1e-12)
        previous = score
    share = float(np.mean(previous < 0))
    assert 0 < uniform_share < 0.5 and share > 1.5 * uniform_share


def test_the_same_seed_gives_the_same_points():
    system = get_system("inverted_pendulum")
    barrier = make_barrier(system, TrainConfig(**SMALL))
    pool = Trainer(system, TrainConfig(**SMALL)).pool.x
    runs = []
    for _ in range(2):
        search = _search(system, refresh=0.2, seed=5)
        for _ in range(3):
            x, _ = search.step(barrier, pool)
        runs.append(x.numpy())
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_search_joins_the_loss_from_attack_start_on():
    trainer = Trainer(get_system("double_integrator"), TrainConfig(**SMALL, attack_points=32, attack_start=0.5))
    steps = []
    for phase, count in trainer.phases():
        for _ in range(count):
            trainer.step(phase)
            steps.append(trainer.attack.x is not None)
    assert not any(steps[:20]) and all(steps[21:])
    # With the term on, L_feas is the samples' term plus attack_weight x the search's mean hinge.
    loss_vol, loss_feas, _ = trainer.losses()
    assert torch.isfinite(loss_feas) and torch.isfinite(loss_vol)


@pytest.mark.parametrize("field, value", [("attack_points", -1), ("attack_trials", 0), ("attack_scale", 0.0),
                                          ("attack_scale", float("nan")), ("attack_refresh", 1.5),
                                          ("attack_start", -0.1), ("attack_weight", float("inf"))])
def test_bad_settings_are_refused(field, value):
    with pytest.raises(ValueError):
        TrainConfig(**{field: value})


def test_the_command_refuses_a_negative_count_with_exit_2(tmp_path, capsys):
    out = tmp_path / "m.pt"
    code = train_cmd.main(["double_integrator", "-o", str(out), "--attack-points", "-5"])
    err = capsys.readouterr().err.splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("pcbf-train: error: argument --attack-points")
    assert not out.exists()
