"""The quadrotor's obstacle flight: the geometry, the nominal controller (it must collide unfiltered), the study's entry."""

from __future__ import annotations

import numpy as np
import pytest

from pcbf_verify.barrier import AnalyticBarrier
from pcbf_verify.filters.base import FilterInputError, Unfiltered
from pcbf_verify.filters.flight import Flight, applies, flight_plot, flight_study, nominal_controller, obstacle_distance
from pcbf_verify.filters.simulate import simulate
from pcbf_verify.systems import get_system


@pytest.fixture(scope="module")
def quadrotor():
    return get_system("quadrotor")


def test_obstacle_distance_is_the_euclidean_distance_to_the_rectangle():
    points = np.array([
        [-0.9, 0.0],  # inside
        [-1.25, 0.125],  # on a corner
        [-2.25, 0.0],  # 1 m left of the face x = -1.25
        [-0.5 + 0.3, 0.125 + 0.4],  # beyond the corner (-0.5, 0.125): 0.5 away
        [-0.9, -1.125],  # 1 m below the face y = -0.125
    ])
    np.testing.assert_allclose(obstacle_distance(points), [0.0, 0.0, 1.0, 0.5, 1.0], atol=1e-12)


def test_the_nominal_controller_flies_through_the_obstacle_to_the_goal(quadrotor):
    """Unfiltered, the cascade reaches the goal from the start region and every path crosses the obstacle."""
    flight = Flight(t_final=6.0, dt=0.05)
    x0 = np.zeros((3, 12))
    x0[:, :3] = [[-2.2, 0.05, 1.4], [-2.0, -0.08, 1.6], [-2.1, 0.0, 1.5]]
    run = simulate(quadrotor, Unfiltered(quadrotor), nominal_controller(quadrotor, flight), x0, flight.t_final,
                   dt=flight.dt, safety=AnalyticBarrier(quadrotor, quadrotor.h))
    path = run.fine_states()
    assert np.all(np.min(obstacle_distance(path), axis=1) == 0.0)
    assert np.all(np.linalg.norm(run.x[:, -1, :3] - np.asarray(flight.goal), axis=1) < 0.1)
    # Inputs inside U at every step; the flight stays well inside the attitude limits of S.
    assert np.all(run.u[..., 0] >= 0) and np.all(np.abs(path[..., 6:8]) < np.pi / 4)


def test_the_study_counts_collisions_and_writes_the_closed_loop_entry(quadrotor):
    """h itself is no barrier for the quadrotor (the obstacle is far from the inputs): unfiltered collides, and the
    entry says so in the closed_loop format the certificate's schema reads."""
    barrier = AnalyticBarrier(quadrotor, quadrotor.h)
    entry, runs = flight_study(barrier, count=4, flight=Flight(t_final=2.5, dt=0.05), seed=1)
    outcome = entry["flight"]["outcome"]
    assert outcome["unfiltered"]["collisions"] == 4 and outcome["unfiltered"]["min_distance"] == 0.0
    assert [r["filter"] for r in entry["rows"]] == ["cbf_qp", "unfiltered"]
    assert entry["passed"] == (outcome["cbf_qp"]["collisions"] == 0 and entry["rows"][0]["left_C"] == 0)
    starts = runs[0].x[:, 0]
    assert np.all(starts[:, 3:] == 0) and np.all(barrier.h(starts) >= 1e-3)
    assert np.all((starts[:, :3] >= Flight().start_lo) & (starts[:, :3] <= Flight().start_hi))
    fig = flight_plot(runs, entry)()
    assert len(fig.axes) == 2
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_the_flight_refuses_other_systems():
    system = get_system("double_integrator")
    assert not applies(system)
    with pytest.raises(FilterInputError, match="12-state quadrotor"):
        flight_study(AnalyticBarrier(system, system.h), count=2)


def test_the_appendix_reports_the_flight_from_its_numbers(quadrotor):
    """The closed-loop section of a certificate with a flight says what the flight's outcome says, counted."""
    import json
    from pathlib import Path

    from certify.appendix import render_appendix

    barrier = AnalyticBarrier(quadrotor, quadrotor.h)
    entry, _ = flight_study(barrier, count=2, flight=Flight(t_final=2.0, dt=0.05), seed=2)
    cert = json.loads((Path(__file__).parents[2] / "reports/double_integrator/certificate.json").read_text())
    cert["closed_loop"] = entry
    markdown, latex = render_appendix(cert, ["closed_loop"])
    raw = entry["flight"]["outcome"]["unfiltered"]
    assert f"Unfiltered: {raw['collisions']} of 2 paths reach the obstacle" in markdown
    assert "The obstacle flight of the source" in markdown and "obstacle flight" in latex
    assert f"{raw['collisions']} unfiltered paths reach the obstacle" in markdown  # the figure's caption
