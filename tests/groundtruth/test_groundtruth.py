"""Ground truth: analytic kernels on a grid, HJ reachability against them, the cache, coverage and leak."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import pcbf_verify.groundtruth as gtm
from pcbf_verify.errors import InputError
from pcbf_verify.groundtruth import (
    GroundTruth,
    GroundTruthError,
    analytic_ground_truth,
    coverage_and_leak,
    ground_truth,
    hj_available,
    hj_ground_truth,
    signed_distance,
)
from pcbf_verify.systems import ControlAffineSystem, InputPolytope, get_system
from tests.helpers import double_integrator_with_a_stable_state

HJ = hj_available()
needs_hj = pytest.mark.skipif(not HJ, reason="optional extra 'hj' (hj-reachability, jax) is not installed")


def indicator(system):
    """The exact analytic kernel as a +-1 function, the independent truth the grids are held to."""
    return lambda x: np.where(system.in_kernel(x), 1.0, -1.0)


def symmetric_difference_to_exact(gt: GroundTruth, system, resolution=800) -> float:
    """vol(K_grid Δ K_exact), sampled one random point per cell."""
    cov = coverage_and_leak(indicator(system), gt, resolution)
    return (cov.area_k - cov.area_intersection) + cov.leak


# ---------------------------------------------------------------------------------------------- analytic


@pytest.mark.parametrize("name", ["double_integrator", "inverted_pendulum", "pendulum_lqr"])
def test_analytic_area_matches_closed_form(name):
    system = get_system(name)
    gt = analytic_ground_truth(system, 241)
    assert gt.source == "analytic"
    assert gt.area() == pytest.approx(system.kernel_area, rel=3e-3)
    # The grid's kernel is the exact one up to the grid: the symmetric difference is a thin band.
    assert symmetric_difference_to_exact(gt, system) < 3e-3 * system.kernel_area


@pytest.fixture(scope="module")
def analytic_di():
    return analytic_ground_truth(get_system("double_integrator"), 241)


def test_analytic_contains_agrees_with_indicator_off_the_boundary(analytic_di):
    system = get_system("double_integrator")
    gt = analytic_di
    rng = np.random.default_rng(1)
    x = rng.uniform(-6.5, 6.5, size=(20000, 2))
    exact = system.in_kernel(x)
    got = gt.contains(x)
    # Disagreement only within a couple of cells of the kernel's boundary.
    near = np.abs(gt.value(x)) < 2 * gt.spacing.max()
    assert np.all(got[~near] == exact[~near])
    assert np.mean(got != exact) < 2e-3
    # Outside the grid nothing is in the kernel, and the value stays finite and negative.
    far = np.array([[100.0, 0.0], [0.0, -40.0], [np.nan, 0.0]])
    assert not gt.contains(far).any()
    value, grad = gt.value_and_gradient(far[:2])
    assert np.all(np.isfinite(value)) and np.all(value < 0) and np.all(np.isfinite(grad))


def test_value_and_gradient_is_the_signed_distance_to_the_braking_curve():
    system = get_system("double_integrator")
    gt = analytic_ground_truth(system, 401)
    # Inside K near the braking curve p = 5 - v^2/2: V is the distance to it, grad V = -normal.
    v = np.linspace(1.0, 3.0, 5)
    p_curve = 5 - v**2 / 2
    normal = np.stack([np.ones_like(v), v], axis=1) / np.sqrt(1 + v**2)[:, None]
    depth = 0.3
    x = np.stack([p_curve, v], axis=1) - depth * normal
    value, grad = gt.value_and_gradient(x)
    assert value == pytest.approx(np.full(5, depth), abs=0.02)
    cos = np.sum(grad * -normal, axis=1) / np.linalg.norm(grad, axis=1)
    assert np.all(cos > 0.99)
    # The gradient is that of the interpolated value: check against central differences.
    eps = 1e-4
    for i in range(2):
        step = np.zeros(2)
        step[i] = eps
        fd = (gt.value(x + step) - gt.value(x - step)) / (2 * eps)
        assert np.allclose(fd, grad[:, i], atol=0.05)


def test_signed_distance_of_a_disk():
    axis = np.linspace(-2, 2, 201)
    X, Y = np.meshgrid(axis, axis, indexing="ij")
    r = np.hypot(X, Y)
    sd = signed_distance(r <= 1.0, (axis[1] - axis[0],) * 2)
    band = np.abs(r - 1.0) < 0.5
    assert np.max(np.abs(sd[band] - (1.0 - r[band]))) < 0.02


# ---------------------------------------------------------------------------------------------- coverage


def test_coverage_and_leak_closed_forms(analytic_di):
    system = get_system("double_integrator")
    gt = analytic_di
    area = system.kernel_area
    # K itself: everything covered, nothing leaks.
    cov = coverage_and_leak(indicator(system), gt, 800)
    assert cov.coverage == pytest.approx(1.0, abs=3e-3)
    assert cov.leak == pytest.approx(0.0, abs=3e-3 * area)
    # A disk of radius 2.5 lies inside K (max of p + v^2/2 on it is 3.625 < 5): coverage 6.25 pi / vol K, no leak.
    disk = coverage_and_leak(lambda x: 6.25 - np.sum(x**2, axis=1), gt, 800)
    assert disk.coverage == pytest.approx(6.25 * np.pi / area, rel=3e-3)
    assert disk.leak == 0.0
    # The whole safe box S: full coverage, leak = vol S - vol K.
    box = coverage_and_leak(lambda x: 5.0 - np.max(np.abs(x), axis=1), gt, 800)
    assert box.coverage == pytest.approx(1.0, abs=3e-3)
    assert box.leak == pytest.approx(100.0 - area, rel=5e-3)
    assert box.leak_fraction == pytest.approx((100.0 - area) / area, rel=5e-3)
    d = box.to_dict()
    assert d["ground_truth"] == "analytic" and set(d) >= {"coverage", "leak", "leak_fraction"}


def test_coverage_accepts_a_barrier_object():
    from pcbf_verify.barrier import AnalyticBarrier

    system = get_system("inverted_pendulum")
    gt = analytic_ground_truth(system, 201)
    x = system.x
    barrier = AnalyticBarrier(system, 0.25 - x[0] ** 2 - x[1] ** 2)  # a disk of radius 0.5, inside K
    cov = coverage_and_leak(barrier, gt, 600)
    assert cov.leak == 0.0
    assert cov.coverage == pytest.approx(0.25 * np.pi / system.kernel_area, rel=5e-3)


def test_bad_inputs_are_clear_errors():
    system = get_system("double_integrator")
    gt = analytic_ground_truth(system, 101)
    with pytest.raises(InputError):
        gt.contains(np.zeros((3, 3)))
    with pytest.raises(InputError):
        coverage_and_leak(lambda x: x[:, 0], gt, (10, 10, 10))
    with pytest.raises(InputError):
        coverage_and_leak(lambda x: np.zeros(2), gt, 50)
    with pytest.raises(InputError):
        analytic_ground_truth(system, (100,))
    with pytest.raises(InputError):
        analytic_ground_truth(system, "fine")
    with pytest.raises(GroundTruthError, match="no analytic"):
        analytic_ground_truth(get_system("quadrotor"))
    with pytest.raises(InputError):
        ground_truth(system, prefer="oracle")


def test_ground_truth_picks_a_source():
    assert ground_truth(get_system("double_integrator"), resolution=101).source == "analytic"
    # 12 states: no analytic kernel and no grid that fits.
    assert ground_truth(get_system("quadrotor")) is None


def test_hj_refuses_what_it_cannot_do():
    with pytest.raises(GroundTruthError, match="2-D or 3-D"):
        hj_ground_truth(get_system("quadrotor"))
    x = ca.SX.sym("x", 2)
    interval = InputPolytope.from_halfspaces([[1.0], [-1.0]], [1.0, 0.5])  # [-0.5, 1] as halfspaces: not flagged a box
    system = ControlAffineSystem(
        name="polytope_input",
        x=x,
        f=ca.vertcat(x[1], 0),
        g=ca.vertcat(0, 1),
        h=1 - x[0] ** 2 - x[1] ** 2,
        state_lo=(-2, -2),
        state_hi=(2, 2),
        inputs=interval,
        state_names=("p", "v"),
        input_names=("u",),
    )
    with pytest.raises(GroundTruthError, match="box input"):
        hj_ground_truth(system)


def test_missing_extra_is_a_clear_error(monkeypatch):
    def broken():
        raise GroundTruthError("Hamilton-Jacobi ground truth needs the optional extra 'hj': pip install ...")

    monkeypatch.setattr(gtm.hj, "import_hj", broken)
    assert not gtm.hj_available()
    with pytest.raises(GroundTruthError, match="pip install"):
        hj_ground_truth(get_system("double_integrator"), (31, 31), use_cache=False)
    # Without the extra a system with an analytic kernel still gets one; HJ-only systems get None.
    assert ground_truth(get_system("inverted_pendulum"), prefer="hj", resolution=101).source == "analytic"


# ---------------------------------------------------------------------------------------------- HJ


@needs_hj
def test_jax_translation_matches_casadi():
    import jax

    jax.config.update("jax_enable_x64", True)
    for name in ("quadrotor", "pendulum_lqr"):
        system = get_system(name)
        f, g = gtm.jax_dynamics(system)
        rng = np.random.default_rng(0)
        for x in system.sample_box(rng, 5):
            out = system.function(x)
            assert np.allclose(np.asarray(jax.jit(f)(x)), np.asarray(out[0]).ravel(), rtol=1e-12, atol=1e-12)
            assert np.allclose(np.asarray(jax.jit(g)(x)), np.asarray(out[1]), rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def hj_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("hj-cache")


@pytest.fixture(scope="module")
def hj_double_integrator(hj_cache):
    return hj_ground_truth(get_system("double_integrator"), (121, 121), cache_dir=hj_cache)


@needs_hj
def test_hj_double_integrator_agrees_with_analytic_kernel(hj_double_integrator):
    system = get_system("double_integrator")
    gt = hj_double_integrator
    assert gt.source == "hj" and gt.info["converged"]
    # Measured 0.08% of the kernel area at 121 x 121; "well under 1%" is the requirement.
    assert symmetric_difference_to_exact(gt, system) < 5e-3 * system.kernel_area
    assert gt.area() == pytest.approx(system.kernel_area, rel=5e-3)


@needs_hj
def test_hj_inverted_pendulum_agrees_with_analytic_kernel(hj_cache):
    system = get_system("inverted_pendulum")
    gt = hj_ground_truth(system, (101, 101), cache_dir=hj_cache)
    assert gt.info["converged"]
    # Measured 0.22% at 101 x 101.
    assert symmetric_difference_to_exact(gt, system) < 5e-3 * system.kernel_area


@needs_hj
def test_hj_lane_keeping_agrees_with_its_closed_form_kernel(hj_cache):
    """The lane-keeping car (examples.user_systems): a periodic heading and a kernel whose boundary has a ridge at
    the heading straight at each wall; the HJ solve and the closed form (turn parallel the shorter way) must agree."""
    system = get_system("examples.user_systems:lane_keeping")
    gt = hj_ground_truth(system, (121, 121), cache_dir=hj_cache)
    assert gt.info["converged"] and gt.periodic == (False, True)
    assert gt.area() == pytest.approx(system.kernel_area, rel=5e-3)
    # Measured 0.07 % of the kernel area at 121 x 121; under 1 % is the requirement.
    assert symmetric_difference_to_exact(gt, system) < 1e-2 * system.kernel_area


@needs_hj
def test_hj_ring_road_agrees_with_its_closed_form_kernel(hj_cache):
    """Three states, two of them periodic (the ring road of examples.user_systems): the HJ kernel on 41^3 nodes is
    the lane's closed-form kernel at every position along the ring."""
    system = get_system("examples.user_systems:ring_road")
    gt = hj_ground_truth(system, (41, 41, 41), cache_dir=hj_cache)
    assert gt.info["converged"] and gt.periodic == (True, False, True)
    assert gt.area() == pytest.approx(system.kernel_area, rel=1e-2)
    cov = coverage_and_leak(indicator(system), gt, 100)
    # Measured: 0.7 % of the kernel's volume in one and not the other at 41^3 (the grid's dissipation at the tips).
    assert (cov.area_k - cov.area_intersection) + cov.leak < 2e-2 * system.kernel_area


@needs_hj
def test_hj_cache_hit_does_not_recompute(hj_double_integrator, hj_cache):
    again = hj_ground_truth(get_system("double_integrator"), (121, 121), cache_dir=hj_cache)
    assert again.info["from_cache"] and not hj_double_integrator.info["from_cache"]
    assert np.array_equal(again.values, hj_double_integrator.values)
    assert all(np.array_equal(a, b) for a, b in zip(again.axes, hj_double_integrator.axes))
    files = list(hj_cache.glob("double_integrator-*.npz"))
    assert len(files) == 1 and not list(hj_cache.glob(".*.tmp"))


@needs_hj
def test_hj_damaged_cache_and_changed_settings_recompute(tmp_path):
    system = get_system("double_integrator")
    first = hj_ground_truth(system, (31, 31), cache_dir=tmp_path, tolerance=1e-3)
    (path,) = tmp_path.glob("*.npz")
    path.write_bytes(b"not an npz file")
    with pytest.warns(RuntimeWarning, match="damaged"):
        second = hj_ground_truth(system, (31, 31), cache_dir=tmp_path, tolerance=1e-3)
    assert not second.info["from_cache"]  # solved again
    assert np.allclose(first.values, second.values)


def test_hj_cache_file_depends_on_every_setting(tmp_path):
    system = get_system("double_integrator")
    base = gtm.hj_cache_file(system, (31, 31), cache_dir=tmp_path)
    assert base.parent == tmp_path and base.name.startswith("double_integrator-") and base.suffix == ".npz"
    assert gtm.hj_cache_file(system, (31, 31), cache_dir=tmp_path) == base
    others = [
        gtm.hj_cache_file(system, (31, 33), cache_dir=tmp_path),
        gtm.hj_cache_file(system, (31, 31), cache_dir=tmp_path, tolerance=2e-4),
        gtm.hj_cache_file(system, (31, 31), cache_dir=tmp_path, target="h"),
        gtm.hj_cache_file(system, (31, 31), cache_dir=tmp_path, time_horizon=10.0),
        gtm.hj_cache_file(get_system("double_integrator", {"sharpness": 10.0}), (31, 31), cache_dir=tmp_path),
    ]
    assert len({base, *others}) == 6
    with pytest.raises(InputError):
        gtm.hj_cache_file(system, (31, 31), tolerance=-1.0)


def drifting_band(u_max: float) -> ControlAffineSystem:
    """theta' = 1 (periodic theta), w' = u, S = {|w - sin theta| <= 1/2}; for u_max >= 1 the kernel is S itself."""
    x = ca.SX.sym("x", 2)
    e = x[1] - ca.sin(x[0])

    def true_safe(z):
        return np.abs(z[:, 1] - np.sin(z[:, 0])) <= 0.5

    return ControlAffineSystem(
        name="drifting_band",
        x=x,
        f=ca.vertcat(1.0, 0.0),
        g=ca.vertcat(0.0, 1.0),
        h=0.25 - e**2,
        state_lo=(-np.pi, -2.0),
        state_hi=(np.pi, 2.0),
        inputs=InputPolytope.box([-u_max], [u_max]),
        state_names=("theta", "w"),
        input_names=("u",),
        periodic=(True, False),
        true_safe=true_safe,
        safe_box=((-np.pi, -1.5), (np.pi, 1.5)),
    )


@needs_hj
def test_hj_periodic_axis_wraps():
    system = drifting_band(1.5)
    # The drift carries values across theta = pi; a non-periodic edge would erode the band from there.
    gt = hj_ground_truth(system, (64, 81), use_cache=False, check_interval=0.5, tolerance=1e-3)
    assert gt.periodic == (True, False)
    assert gt.axes[0][-1] == pytest.approx(np.pi) and len(gt.axes[0]) == 65
    assert gt.area() == pytest.approx(2 * np.pi, rel=1.5e-2)
    # Same point, one period apart: same answer.
    x = np.array([[0.3, np.sin(0.3) + 0.2], [0.3 + 2 * np.pi, np.sin(0.3) + 0.2], [3.0, np.sin(3.0) - 0.6]])
    assert gt.contains(x).tolist() == [True, True, False]
    v = gt.value(x)
    assert v[0] == pytest.approx(v[1])


def test_default_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("PCBF_VERIFY_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert gtm.default_cache_dir() == tmp_path / "xdg" / "pcbf-verify" / "hj"
    monkeypatch.setenv("PCBF_VERIFY_CACHE", str(tmp_path / "mine"))
    assert gtm.default_cache_dir() == tmp_path / "mine" / "hj"
    monkeypatch.delenv("PCBF_VERIFY_CACHE")
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert str(gtm.default_cache_dir()).endswith(".cache/pcbf-verify/hj")


@needs_hj
@pytest.mark.slow
def test_hj_three_dimensional_kernel():
    system = double_integrator_with_a_stable_state()
    gt = hj_ground_truth(system, (31, 31, 11), use_cache=False)
    assert gt.values.shape == (31, 31, 11) and gt.info["converged"]
    # A coarse grid (11 nodes across z): measured 5.6% symmetric difference, HJ on the conservative side.
    cov = coverage_and_leak(indicator(system), gt, (120, 120, 30))
    assert (cov.area_k - cov.area_intersection) + cov.leak < 0.08 * system.kernel_area
    assert cov.leak < 0.08 * system.kernel_area
    # The analytic kernel of the same 3-D system agrees much better (no dissipation).
    exact = analytic_ground_truth(system, (61, 61, 25))
    assert exact.area() == pytest.approx(system.kernel_area, rel=1e-2)


def test_draw_kernel_beside_a_set(tmp_path, analytic_di):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    X, Y, V = gtm.kernel_slice(analytic_di)
    assert X.shape == V.shape == (241, 241)
    fig, ax = plt.subplots()
    contour = gtm.draw_kernel(ax, analytic_di)
    # The drawn boundary lies on the analytic kernel's boundary: p = +-(5 - v^2/2) or p = +-5.
    vertices = np.concatenate([path.vertices for path in contour.get_paths() if len(path.vertices)])
    p, v = vertices[:, 0], vertices[:, 1]
    on_curve = np.minimum(np.abs(np.abs(p) - 5.0), np.abs(np.sign(v) * p - (5 - v**2 / 2)))
    assert np.max(on_curve) < 0.05
    ax.legend()
    fig.savefig(tmp_path / "k.png")
    plt.close(fig)
    with pytest.raises(InputError):
        gtm.kernel_slice(analytic_di, dims=(0, 0))
