"""The default rate of alpha: gamma from the system's rate of h, checked against a closed form."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from learner.config import TrainConfig
from learner.rate import RATE_FLOOR, default_gamma, h_rate, one_figure
from learner.train import make_barrier
from pcbf_verify.systems import get_system
from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope


def scaled_integrator(speed: float) -> ControlAffineSystem:
    """x' = speed u, |u| <= 1, h = 1 - x^2: max_u |h'| = 2 speed |x|, whose median over S = [-1, 1] is speed."""
    x = ca.SX.sym("x", 1)
    return ControlAffineSystem(name="scaled_integrator", x=x, f=ca.SX.zeros(1, 1), g=ca.SX(speed), h=1.0 - x[0] ** 2,
                               state_lo=(-1.5,), state_hi=(1.5,), inputs=InputPolytope.box([-1.0], [1.0]),
                               state_names=("x",), input_names=("u",), safe_box=((-1.0,), (1.0,)))


@pytest.mark.parametrize("speed", [0.3, 1.0, 4.0, 25.0])
def test_rate_matches_the_closed_form(speed):
    # median of 2 speed |x| for x uniform in [-1, 1] is speed; the largest h is 1 (sampled: just below).
    assert h_rate(scaled_integrator(speed)) == pytest.approx(speed, rel=0.02)


@pytest.mark.parametrize("speed, gamma", [(0.3, RATE_FLOOR), (1.0, 1.0), (2.44, 2.0), (7.01, 7.0), (28.0, 30.0)])
def test_default_gamma_is_the_rate_to_one_figure_never_below_the_floor(speed, gamma):
    assert default_gamma(scaled_integrator(speed)) == pytest.approx(gamma)


def test_one_figure():
    assert [one_figure(v) for v in (0.434, 2.46, 7.94, 12.4, 1.049)] == pytest.approx([0.4, 2.0, 8.0, 10.0, 1.0])
    with pytest.raises(ValueError):
        one_figure(0.0)


def test_catalog_rates_and_the_trained_barrier_takes_them():
    # The slow catalog systems keep the former gamma = 1; the quadrotors get their rate.
    expected = {"double_integrator": 1.0, "inverted_pendulum": 1.0, "dubins_car": 1.0, "planar_quadrotor": 5.0}
    for name, gamma in expected.items():
        system = get_system(name)
        assert default_gamma(system) == pytest.approx(gamma), name
        assert make_barrier(system, TrainConfig(hidden=(4,), gamma="rate")).alpha.gamma == pytest.approx(gamma)
    # The default stays gamma = 1 (the rate is an option: pendulum_lqr lost its certificate with it, docs/training.md).
    assert make_barrier(get_system("planar_quadrotor"), TrainConfig(hidden=(4,))).alpha.gamma == 1.0
    with pytest.raises(ValueError):
        TrainConfig(gamma="fast")


def test_a_safe_set_without_samples_gives_the_floor():
    x = ca.SX.sym("x", 1)
    empty = ControlAffineSystem(name="empty", x=x, f=ca.SX.zeros(1, 1), g=ca.SX(1.0), h=-1.0 - x[0] ** 2,
                                state_lo=(-1.0,), state_hi=(1.0,), inputs=InputPolytope.box([-1.0], [1.0]),
                                state_names=("x",), input_names=("u",))
    assert h_rate(empty) is None
    assert default_gamma(empty) == RATE_FLOOR
    assert np.isfinite(default_gamma(get_system("quadrotor")))


def test_cli_gamma_rate_is_recorded_and_the_model_loads(tmp_path):
    from pcbf_verify.app.train_cmd import main as train_main
    from pcbf_verify.checkpoint import load_model

    out = tmp_path / "pq.pt"
    code = train_main(["planar_quadrotor", "-o", str(out), "--gamma", "rate", "--iterations", "6", "--init-iterations",
                       "2", "--final-iterations", "2", "--samples", "64", "--hidden", "4,4", "--quiet"])
    assert code == 0
    loaded = load_model(out)
    assert loaded.barrier.alpha.gamma == pytest.approx(5.0)
    assert loaded.training["gamma"] == "rate" and loaded.training["adapted"]["gamma"] == pytest.approx(5.0)
