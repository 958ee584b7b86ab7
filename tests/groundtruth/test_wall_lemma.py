"""The straight-wall lemma's lost band (benchmarks/dubins_pieces.py) against its closed form at single points."""

import numpy as np
import pytest

from benchmarks.dubins_pieces import wall_lost


def _at(x, y, theta, senses, arena=4.0, radius=1.0):
    axes = [np.array([x]), np.array([y]), np.array([theta])]
    return bool(wall_lost(axes, arena, radius, senses)[0, 0, 0])


@pytest.mark.parametrize("theta, y, lost", [
    (-np.pi + 1e-9, 1.5, True),   # west along the bottom wall, against the counter-clockwise sense: 0 <= 1.5 < 2
    (-np.pi + 1e-9, 2.5, False),  # beyond R (1 - cos phi) = 2
    (-3 * np.pi / 4, 0.5, True),  # R (1 + cos) = 0.29 <= 0.5 < R (1 - cos) = 1.71: the kernel keeps it, a C without a cut not
    (-3 * np.pi / 4, 0.2, False),  # below R (1 + cos): outside the kernel already, not counted as lost
    (-np.pi / 4, 0.5, False),     # toward the wall but with the sense: the kernel's own boundary is smooth there
    (3 * np.pi / 4, 0.5, False),  # away from the wall
])
def test_bottom_wall_band(theta, y, lost):
    assert _at(2.0, y, theta, (1, 1, 1, 1)) is lost


def test_the_other_sense_mirrors_the_band():
    assert _at(2.0, 0.5, -np.pi / 4, (-1, 1, 1, 1)) is True  # east-south-east is against the clockwise sense
    assert _at(2.0, 0.5, -3 * np.pi / 4, (-1, 1, 1, 1)) is False


def test_the_right_wall_is_the_bottom_wall_turned():
    # At the right wall (x = 4) the counter-clockwise sense heads north; south-east-ish headings are against it.
    assert _at(3.5, 2.0, -np.pi / 4, (1, 1, 1, 1)) is True
    assert _at(3.5, 2.0, np.pi / 4, (1, 1, 1, 1)) is False
