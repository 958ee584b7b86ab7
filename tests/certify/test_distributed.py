"""Distributed certification: grid chunks, proof subtrees and statistical samples give the same results anywhere.

The fast tests run the task path in-process through a stand-in session (the barrier pickled and
unpickled as on a worker); one test starts a real ``dask scheduler`` and ``dask worker``
processes on 127.0.0.1 and compares 1 and 2 workers with the in-process run.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from certify.cluster import ClusterSpec, barrier_from_bytes, check_address, open_session, pack_barrier
from certify.distributed import falsify_distributed, prove_distributed
from certify.evaluator import FastEvaluator
from certify.falsify import falsify
from certify.grid import grid_check, sampling_box
from certify.sampling_tasks import boundary_points, plan_samples
from certify.statistical import StatisticalConfig, statistical_check, statistical_section
from pcbf_verify.checkpoint import load_model
from pcbf_verify.errors import InputError

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "reports" / "double_integrator" / "model.pt"
VOLATILE = {"seconds", "task_seconds", "execution", "where", "seconds_per_start", "build_seconds"}
SEEDS = np.array([[0.5, -0.5], [3.0, 1.0], [-4.0, 0.2], [1.0, 1.0]])


class InlineSession:
    """A stand-in Session: each task gets the barrier through pack/unpack, as a worker would, and runs here."""

    description = "inline stand-in"

    def map(self, fn, barrier, items):
        data = pack_barrier(barrier)
        return [fn(barrier_from_bytes(data), item) for item in items]


def _stable(value):
    """Figures without timings and the cluster's description, arrays as lists: what must not depend on workers."""
    if isinstance(value, dict):
        return {k: _stable(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, (list, tuple)):
        return [_stable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def _summary(result) -> dict:
    return {"status": result.status, "figures": _stable(result.figures),
            "counterexamples": [(tuple(c.x), c.c) for c in result.counterexamples]}


def _runs(barrier, session) -> dict:
    """The three distributed checks with small budgets (a box budget, not a time budget, so the counts are exact)."""
    stat = StatisticalConfig(nlp_starts=6, boundary_samples=1000, task_samples=600, session=session)
    return {
        "grid": _summary(grid_check(barrier, resolution=400, session=session)),
        "nlp": _summary(falsify_distributed(barrier, starts=30, seed_points=SEEDS, seed=2, session=session)),
        "proof": _summary(prove_distributed(barrier, max_boxes=400, max_seconds=300, session=session, tasks=4)),
        "statistical": _summary(statistical_check(barrier, samples=2000, seed=3, config=stat)),
    }


@pytest.fixture(scope="module")
def barrier():
    return load_model(MODEL).barrier


@pytest.fixture(scope="module")
def in_process(barrier):
    return _runs(barrier, None)


def test_the_task_path_gives_the_in_process_results(barrier, in_process):
    """Chunked grid (2 tasks), 4 proof subtrees, 4 + 2 sample tasks and IPOPT tasks: as without a session."""
    assert in_process["grid"]["figures"]["points"] == 160_000  # more than one grid task
    assert in_process["statistical"]["figures"]["boundary"]["tasks"] == 2
    assert in_process["statistical"]["figures"]["nlp"]["starts"] == 6
    assert _runs(barrier, InlineSession()) == in_process


def test_the_nlp_tasks_solve_the_starts_falsify_solves(barrier, in_process):
    plain = falsify(barrier, starts=30, seed_points=SEEDS, seed=2).figures
    tasks = in_process["nlp"]["figures"]
    assert tasks["tasks"] == 2 and tasks["seeded_starts"] == plain["seeded_starts"] == 4
    for key in ("starts", "failed_solves", "return_statuses", "best_t", "best_x", "candidates"):
        assert tasks[key] == plain[key], key


def test_the_statistical_check_states_both_bounds(barrier, in_process):
    f = in_process["statistical"]["figures"]
    assert in_process["statistical"]["status"] == "passed"
    assert f["samples"] == 2000 and f["violation_bound"] == pytest.approx(np.log(1e6) / 2000)
    near = f["boundary"]
    assert near["samples"] == 1000 and near["violation_bound"] == pytest.approx(np.log(1e6) / 1000)
    assert 0 <= near["h_theta_max"] < 1e-6  # the points lie on dC (h_theta >= 0 and tiny)
    assert "bisection steps" in near["distribution"]
    section = statistical_section(f, None)
    assert section["statement"].startswith("With confidence 1 - beta = 1 - 1e-06 over the 2000 samples (uniform on C")
    assert "P[c(x) < m] <= eps = ln(1/beta)/N" in section["statement"]
    assert "1 - 2e-06 (union bound)" in section["boundary"]["statement"]


def test_boundary_points_are_on_the_boundary_of_c(barrier):
    evaluator = FastEvaluator(barrier)
    lo, hi = sampling_box(barrier)
    rng = np.random.default_rng(1)
    u = lo + (hi - lo) * rng.random((4000, 2))
    u = u[evaluator.evaluate(u, keep=("h_theta",))["h_theta"] >= 0][:200]
    x = boundary_points(evaluator, u, rng, lo, hi)
    h = barrier.evaluate(x)["h_theta"]
    assert np.all(h >= 0) and np.all(h < 1e-6)


def test_sample_tasks_depend_on_n_only():
    assert plan_samples(10_000_000) == [250_000] * 40
    assert plan_samples(1001, 500) == [334, 334, 333] and sum(plan_samples(12_345, 1000)) == 12_345


@pytest.mark.parametrize("spec, words", [
    (ClusterSpec(workers=0), "--workers must be an integer >= 1"),
    (ClusterSpec(workers=2, scheduler="tcp://127.0.0.1:8786"), "exclude each other"),
    (ClusterSpec(scheduler="127.0.0.1:8786"), "not a scheduler address"),
    (ClusterSpec(scheduler="tcp://127.0.0.1:99999"), "not a scheduler address"),
])
def test_bad_cluster_specs_are_one_line_input_errors(spec, words):
    with pytest.raises(InputError, match=words):
        spec.validate()


def test_the_address_rule():
    assert check_address(" tcp://10.0.0.5:8786 ") == "tcp://10.0.0.5:8786"
    assert check_address("tls://node-1.cluster:8786") == "tls://node-1.cluster:8786"
    for bad in ("", "tcp://", "tcp://host", "http://host:8786", "tcp://host:port", "tcp://ho st:1"):
        with pytest.raises(InputError):
            check_address(bad)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]




def _dask(*args: str) -> subprocess.Popen:
    dask = Path(sys.executable).with_name("dask")
    return subprocess.Popen([str(dask), *args], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def _stop(processes: list[subprocess.Popen]) -> None:
    for p in reversed(processes):
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in reversed(processes):
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)


@pytest.fixture(scope="module")
def real_cluster():
    """`dask scheduler` and two `dask worker` processes on a free port of 127.0.0.1, torn down whatever happens.

    Started before the in-process baseline is computed, so the workers import torch meanwhile.
    """
    pytest.importorskip("distributed")
    address = f"tcp://127.0.0.1:{_free_port()}"
    host, port = address[len("tcp://"):].split(":")
    processes = [_dask("scheduler", "--host", host, "--port", port, "--no-dashboard")]
    try:
        worker = ["worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard", "--no-nanny",
                  "--preload", "certify.sampling_tasks"]
        processes += [_dask(*worker), _dask(*worker)]
        yield address
    finally:
        _stop(processes)
        assert all(p.poll() is not None for p in processes)


def test_a_real_scheduler_with_two_then_one_worker_gives_the_in_process_results(barrier, real_cluster, in_process):
    with open_session(ClusterSpec(scheduler=real_cluster)) as session:
        session.client.wait_for_workers(2, timeout=60)
        assert session.workers == 2 and session.description == f"scheduler {real_cluster}"
        assert _runs(barrier, session) == in_process
        session.client.retire_workers(workers=[sorted(session.client.scheduler_info()["workers"])[0]])
        assert session.workers == 1
        assert _runs(barrier, session) == in_process


def test_a_local_cluster_opens_and_closes():
    pytest.importorskip("distributed")
    with open_session(ClusterSpec(workers=1)) as session:
        assert session.workers == 1 and session.client.submit(sum, [1, 2]).result() == 3
    assert session.client.status == "closed"


def test_subtrees_that_start_after_the_deadline_stay_undecided(barrier, monkeypatch):
    """A proof whose time runs out before some subtrees start ends inconclusive with them undecided (no crash).

    The benchmark's 6-state proof on 2 workers hit this: the late subtrees returned their box in the wrong shape.
    """
    import certify.distributed as D

    clock = iter(range(0, 10**6, 1000))  # every time.time() call jumps 1000 s: only the first subtree has time left
    monkeypatch.setattr(D.time, "time", lambda: float(next(clock)))
    result = prove_distributed(barrier, max_boxes=400, max_seconds=1500, session=None, tasks=4)
    assert result.status == "inconclusive"
    undecided = result.artifacts["undecided"]
    assert undecided.ndim == 3 and undecided.shape[1:] == (2, barrier.system.n) and len(undecided) >= 3
