"""Session 10 hostile-input audit, second part: the defects it left outside the app layer.

Each test here failed before its fix: the Dask connection (certify/cluster.py) let distributed's own exceptions
through, CertifyOptions took budgets the command line refuses, SafeSetPool and TrainConfig raised the wrong error
or none, and every benchmark ended bad input with a traceback (or argparse's usage block) instead of one line and
exit code 2.  The benchmarks are only driven into their refusals (each case fails fast without its fix too), and
every case that could write results is pointed at tmp_path, never at benchmarks/results.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import runpy
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import learner.sampling
from certify.certification import CertifyOptions
from certify.cluster import ClusterSpec, open_session
from learner.config import TrainConfig
from learner.sampling import SafeSetPool
from pcbf_verify import get_system
from pcbf_verify.app.certify_cmd import MAX_GRID, MAX_SAMPLES, MAX_STARTS  # pcbf-certify's bounds
from pcbf_verify.errors import InputError
from tests.helpers import not_a_scheduler

REPO = Path(__file__).resolve().parents[2]


# --- 1. certify.cluster: a scheduler address that answers but is not a Dask scheduler -----------------------------


@pytest.mark.parametrize("protocol", ["tcp", "tls"])
def test_open_session_refuses_a_server_that_is_not_a_dask_scheduler(protocol):
    # was: MemoryError (the HTTP reply read as a frame of exabytes) for tcp://, TypeError (no TLS configuration) for
    # tls://, out of certify.cluster.open_session; only pcbf-certify's and pcbf-train's own wrapper caught them.
    pytest.importorskip("distributed")
    server, port = not_a_scheduler()
    try:
        with pytest.raises(InputError, match=r"^cannot use the Dask scheduler at .*: the handshake failed") as info:
            with open_session(ClusterSpec(scheduler=f"{protocol}://127.0.0.1:{port}")):
                pass
    finally:
        server.close()
    assert "\n" not in str(info.value)


# --- 2. CertifyOptions.validate: the command line's upper bounds, for the Python API too ----------------------------


@pytest.mark.parametrize(
    "options, pattern",
    [
        (dict(grid=MAX_GRID + 1), "grid resolution must be in 2..10000"),  # was: accepted (10^8+ points held at once)
        (dict(starts=MAX_STARTS + 1), "NLP starts must be in 0..1000000"),  # was: accepted
        (dict(statistical_samples=MAX_SAMPLES + 1), "at most 1000000000"),  # was: accepted (days of sampling)
        (dict(statistical_samples=10**20), "at most 1000000000"),
        # was: "... at least 4.6e+301 samples are needed", as if the user could give them
        (dict(epsilon=1e-300), r"needs N = .* more than the 1000000000 a run draws"),
        (dict(epsilon=1e-9, statistical_samples=MAX_SAMPLES), r"needs N = .* more than the 1000000000"),
    ],
)
def test_certify_options_refuse_the_budgets_the_command_line_refuses(options, pattern):
    with pytest.raises(InputError, match=pattern):
        CertifyOptions(**options).validate()
    # ... and take the largest ones pcbf-certify takes
    CertifyOptions(grid=MAX_GRID, starts=MAX_STARTS, statistical_samples=MAX_SAMPLES, epsilon=0.1).validate()


# --- 3. SafeSetPool: an empty safe set is the user's input error ------------------------------------------------------


def test_an_empty_safe_set_is_an_input_error_in_one_line(monkeypatch):
    # was: ValueError, a traceback (exit 4) where a caller does not pre-check, and pcbf-train --resume's restore
    # (which catches ValueError) called the loop state "damaged"
    monkeypatch.setattr(learner.sampling, "sample_safe_set", functools.partial(learner.sampling.sample_safe_set, tries=3))
    system = get_system("double_integrator")
    empty = dataclasses.replace(system, h=-1 - system.x[0] ** 2)
    with pytest.raises(InputError, match=r"^system 'double_integrator': no sample of S = \{h >= 0\} found") as info:
        SafeSetPool(empty, 64, np.random.default_rng(0))
    assert "\n" not in str(info.value)


# --- 4. TrainConfig: the loss weights and the band of Omega_beta ------------------------------------------------------


@pytest.mark.parametrize(
    "field, value",
    [
        ("lambda_feas", -1.0),  # was: accepted, a loss that rewards violations
        ("lambda_feas", float("nan")),  # was: accepted, NaN weights after the first step
        ("lambda_feas", float("inf")),
        ("lambda_vol", -0.5),
        ("lambda_vol", float("nan")),
        ("eps_lb", float("nan")),
        ("eps_lb", float("-inf")),
        ("eps_ub", -0.1),
        ("eps_ub", float("nan")),
        ("eps_ub", float("inf")),
        ("lambda_feas", "10"),
    ],
)
def test_train_config_refuses_bad_weights_and_bands(field, value):
    with pytest.raises(ValueError, match=field):
        TrainConfig(**{field: value})
    # ... and keeps what pcbf-train takes: any finite --eps-lb (the band's lower edge may lie below beta L_feas),
    # --eps-ub >= 0 (or None: adapted), weights >= 0
    TrainConfig(lambda_feas=0.0, lambda_vol=0.0, eps_lb=-0.5, eps_ub=0.0)
    TrainConfig(lambda_feas=np.float64(2.0), eps_ub=None)


# --- 5. benchmarks/*.py: bad input is one line on stderr and exit code 2 --------------------------------------------


def _run_benchmark(module: str, argv: list[str], monkeypatch, capsys) -> str:
    """``python -m benchmarks.MODULE ARGV`` in this process; returns its one error line (asserted)."""
    monkeypatch.setattr(sys, "argv", [f"{module}.py", *argv])
    monkeypatch.setattr(sys, "path", list(sys.path))  # some benchmarks put the repository on it
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # runpy: the module was imported before (by other tests)
        with pytest.raises(SystemExit) as info:
            runpy.run_module(f"benchmarks.{module}", run_name="__main__", alter_sys=False)
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert info.value.code == 2, err
    assert len(lines) == 1 and lines[0].startswith(f"{module}: error: ") and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize(
    "module, argv, pattern",
    [
        # was: InputError's traceback, exit 1
        ("bench_flight", ["--model", "/nonexistent.pt", "--out", "{tmp}"], "/nonexistent.pt: no such file"),
        ("dubins_pieces", ["--resolution", "0", "--out", "{tmp}"], "--resolution: must be at least 8"),
        # was: ValueError (max() of an empty sequence) building a 0-state system
        ("bench_prover", ["--dims", "0", "--out", "{tmp}/prover"], "--dims: must be at least 1"),
        # was: CalledProcessError of git show
        ("bench_certify_checks", ["--baseline-rev", "no-such-revision-xyz", "--systems", "double_integrator",
                                  "--random-only", "--grid-only", "--points", "100"], "--baseline-rev no-such-revision"),
        # was: argparse's usage block and its error, two lines
        ("bench_certify_checks", ["--repeats", "many"], "--repeats: must be an integer"),
        ("bench_filters", ["--trajectories", "0", "--out", "{tmp}/filters.md"], "--trajectories: must be at least 1"),
        ("hj_start", ["--steps", "many", "--out", "{tmp}"], "--steps: must be an integer"),
        # was: FileNotFoundError
        ("bench_loop", ["--from-json", "{tmp}/missing.json", "--out", "{tmp}"], "--from-json"),
        # was: TrainConfig's ValueError
        ("bench_train", ["--systems", "double_integrator", "--methods", "nope", "--out", "{tmp}"],
         "--methods: invalid choice: 'nope'"),
        # was: exit 0, a results table of pcbf-train's refusals
        ("bench_quadrotor_train", ["--gammas", "-1", "--models", "{tmp}/m", "--out", "{tmp}"], "--gammas: expected"),
        ("bench_seeds", ["--systems", "double_integrator", "--seeds", "-1", "--models", "{tmp}/m", "--out", "{tmp}"],
         "--seeds: must be at least 0"),
        # was: FileNotFoundError of reports/pendulum_lqr/certificate.json; SOSConfig's ValueError
        ("bench_sos", ["--systems", "pendulum_lqr", "--out", "{tmp}"], "no committed report reports/pendulum_lqr"),
        ("bench_sos", ["--systems", "double_integrator", "--degrees", "3", "--out", "{tmp}"], "must be an even integer"),
        # was: CalledProcessError of the measurement process
        ("bench_statistical", ["--model", "/nonexistent.pt", "--samples", "2000", "--starts", "0", "--out", "{tmp}"],
         "/nonexistent.pt: no such file"),
        # was: ProcessPoolExecutor's ValueError
        ("fuzz_models", ["--workers", "0", "--mutants", "1", "--cli", "0", "--out", "{tmp}"],
         "--workers: must be at least 1"),
        ("prover_anatomy", ["--models", "/nonexistent.pt", "--out", "{tmp}"], "/nonexistent.pt: no such file"),
    ],
)
def test_a_benchmark_refuses_bad_input_in_one_line(module, argv, pattern, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # a relative default output lands here, never in benchmarks/results
    line = _run_benchmark(module, [a.replace("{tmp}", str(tmp_path)) for a in argv], monkeypatch, capsys)
    assert pattern in line, line


def test_python_m_benchmark_with_a_missing_model_is_one_line(tmp_path):
    # the audit's example, as a user runs it: was a traceback and exit code 1
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    run = subprocess.run([sys.executable, "-m", "benchmarks.bench_flight", "--model", "/nonexistent.pt", "--out",
                          str(tmp_path)], capture_output=True, text=True, env=env, timeout=120, cwd=REPO)
    assert run.returncode == 2, run.stderr[-2000:]
    assert run.stderr.splitlines() == ["bench_flight: error: /nonexistent.pt: no such file"], run.stderr
    assert list(tmp_path.iterdir()) == []
