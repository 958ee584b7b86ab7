"""The committed lane reports (reports/lane_keeping/, reports/ring_road/): sound certificates of learned sets of a
periodic 2-state system whose kernel has ridges and of the same lane on a ring road (3 states), held to the kernels'
closed form.

Checked independently of the prover: the condition at points of C from torch's autograd (uniform in X and just inside
the boundary of C), C inside the closed-form kernel, and (the lane) C holding states on both sides of a ridge's tip
that no barrier without a cut could hold together (docs/training.md, "A smooth barrier can cut C").
"""

from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from pcbf_verify.checkpoint import load_model
from tests.helpers import assert_sound_committed_report, condition_by_autograd, points_of_c_and_its_boundary

REPORTS = Path(__file__).resolve().parents[2] / "reports"
REPORT = REPORTS / "lane_keeping"
SYSTEM = "examples.user_systems:lane_keeping"


@pytest.mark.parametrize("name, n, periodic, coverage", [
    ("lane_keeping", 2, (False, True), 0.95),
    ("ring_road", 3, (True, False, True), 0.90),
])
def test_the_committed_lane_report_is_a_sound_certificate_inside_the_closed_form_kernel(name, n, periodic, coverage):
    report = REPORTS / name
    assert_sound_committed_report(report)
    barrier = load_model(report / "model.pt", system=f"examples.user_systems:{name}").barrier
    system = barrier.system
    assert system.n == n and system.periodic == periodic
    points = points_of_c_and_its_boundary(barrier, 200_000)
    assert len(points) > 100_000
    assert np.all(system.in_kernel(points))  # C inside the closed-form kernel: no point of C is doomed
    h_theta, c = condition_by_autograd(barrier, points)
    assert np.all(h_theta >= -1e-12)
    assert c.min() >= 0, c.min()
    # Coverage from uniform samples of X against the closed form (the reports' 96.0 % and 91.9 % came from their
    # 10^6-point grids).
    x = system.sample_box(np.random.default_rng(1), 400_000)
    kernel, in_c = system.in_kernel(x), barrier.h(x) >= 0
    assert np.all(kernel[in_c]) and np.mean(in_c[kernel]) > coverage


def _component_labels(mask: np.ndarray) -> np.ndarray:
    """Connected components of a (y, psi) grid mask, psi periodic (the last column touches the first)."""
    labels, count = ndimage.label(mask)
    parent = list(range(count + 1))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for a, b in zip(labels[:, 0], labels[:, -1]):  # join across the seam psi = -pi ~ pi
        if a and b:
            parent[root(a)] = root(b)
    return np.vectorize(root)(labels)


def test_the_lane_keeping_set_turns_both_ways_at_one_wall():
    """At y = 0.7, headings 0.64 and 2.5 rad point at the upper wall from either side of straight at it; both are in
    one connected piece of the kernel (round the ridge's tip below y = 0).  A set whose boundary near the wall is a
    graph over the heading must turn one way there and excludes one of them (the other turn brings the car within
    R (1 - cos psi) or R (1 + cos psi) = 1.8 of the wall, more than its 0.3); the certified set holds both, in two
    pieces: the cut runs between them."""
    barrier = load_model(REPORT / "model.pt", system=SYSTEM).barrier
    system = barrier.system
    both = np.array([[0.7, 0.64], [0.7, 2.5]])
    assert np.all(barrier.h(both) > 0.1) and np.all(system.in_kernel(both))
    ys, psis = np.linspace(-1.25, 1.25, 401), np.linspace(-np.pi, np.pi, 801)[:-1]  # psi = pi is psi = -pi
    grid = np.stack(np.meshgrid(ys, psis, indexing="ij"), axis=-1).reshape(-1, 2)
    at = [(np.argmin(abs(ys - y)), np.argmin(abs(psis - p))) for y, p in both]
    in_c = _component_labels((barrier.h(grid) >= 0).reshape(len(ys), len(psis)))
    in_k = _component_labels(system.in_kernel(grid).reshape(len(ys), len(psis)))
    assert in_k[at[0]] == in_k[at[1]] != 0
    assert 0 != in_c[at[0]] != in_c[at[1]] != 0
