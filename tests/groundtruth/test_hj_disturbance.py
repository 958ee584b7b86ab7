"""The robust HJ kernel (an additive disturbance against the controller) against its closed form.

The double integrator with v' = u + d, |u| <= 1, |d| <= delta can brake at 1 - delta only, so its robust
kernel is the analytic one with the braking parabola p = 5 - v^2 / (2 (1 - delta)): an independent truth.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import pcbf_verify.groundtruth as gtm
from pcbf_verify.errors import InputError
from pcbf_verify.groundtruth.__main__ import main as groundtruth_main
from pcbf_verify.groundtruth.hj import hj_cache_file, hj_ground_truth
from pcbf_verify.systems import get_system

needs_hj = pytest.mark.skipif(not gtm.hj_available(), reason="optional extra 'hj' not installed")
DELTA = 0.3


def _robust_kernel(z: np.ndarray, delta: float) -> np.ndarray:
    p, v = z[:, 0], z[:, 1]
    a = 1.0 - delta
    inside = (np.abs(p) <= 5) & (np.abs(v) <= 5)
    return inside & np.where(v >= 0, p <= 5 - v**2 / (2 * a), p >= -5 + v**2 / (2 * a))


@needs_hj
def test_the_robust_kernel_is_the_closed_form_with_weaker_braking(tmp_path):
    system = get_system("double_integrator")
    gt = hj_ground_truth(system, resolution=121, cache_dir=tmp_path, progress=False, disturbance=[0.0, DELTA])
    assert gt.info["disturbance"] == [0.0, DELTA]
    g = np.linspace(-6, 6, 401)
    z = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    hj_in = gt.value(z) >= 0
    truth, nominal = _robust_kernel(z, DELTA), _robust_kernel(z, 0.0)
    assert truth.sum() < 0.9 * nominal.sum()  # the disturbance costs the kernel something the test can see
    mismatch = (hj_in != truth).sum() / truth.sum()
    assert mismatch < 0.01, mismatch  # measured: 0.14 % at 121^2 (19 % against the nominal kernel)
    assert (hj_in != nominal).sum() / truth.sum() > 3 * mismatch  # it is the robust kernel, not the nominal one


def test_no_disturbance_keeps_the_cache_key_and_a_bad_one_is_refused(tmp_path):
    system = get_system("double_integrator")
    plain = hj_cache_file(system, resolution=41, cache_dir=tmp_path)
    for none in (None, 0.0, [0, 0]):
        assert hj_cache_file(system, resolution=41, cache_dir=tmp_path, disturbance=none) == plain
    robust = hj_cache_file(system, resolution=41, cache_dir=tmp_path, disturbance=[0, DELTA])
    assert robust != plain
    assert hj_cache_file(system, resolution=41, cache_dir=tmp_path, disturbance=[0, 0.2]) != robust
    for bad in (-0.1, [0.1, 0.1, 0.1], [float("nan"), 0], [True, 0], "0.1", [0, float("inf")]):
        with pytest.raises(InputError, match="disturbance must be"):
            hj_cache_file(system, resolution=41, cache_dir=tmp_path, disturbance=bad)


@needs_hj
def test_the_command_line_takes_a_disturbance(tmp_path, capsys):
    args = ["double_integrator", "--resolution", "41", "--cache-dir", str(tmp_path), "--samples", "200"]
    assert groundtruth_main([*args, "--disturbance", "0", str(DELTA)]) == 0
    robust = json.loads(capsys.readouterr().out)
    assert groundtruth_main(args) == 0
    plain = json.loads(capsys.readouterr().out)
    assert robust["area"] < 0.95 * plain["area"] and robust["disturbance"] == [0.0, DELTA] and plain["disturbance"] is None
    assert groundtruth_main([*args, "--disturbance", "-1"]) == 2
    assert "disturbance must be" in capsys.readouterr().err
    assert groundtruth_main(["double_integrator", "--source", "analytic", "--disturbance", "0.1"]) == 2
    assert "--disturbance needs --source hj" in capsys.readouterr().err
