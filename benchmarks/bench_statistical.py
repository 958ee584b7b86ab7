"""The statistical check at 12-D scale: throughput, time and peak memory, in-process and on a local Dask cluster.

For the 12-state quadrotor (4 inputs, box U with 16 vertices), on a model file (default: the quick
model benchmarks/models/quadrotor_quick.pt, `pcbf-train quadrotor --iterations 300`):

* throughput of the full condition c(x) = max over the 16 vertices (h_theta, its gradient, f, g at
  every point, nothing skipped), in samples/s: in-process (FastEvaluator, its 2 threads) and as
  tasks on a local cluster of ``--workers`` processes (one thread each, points drawn in the tasks);
* the statistical check with N samples of C (default 10^7) and its boundary sample (N/10 points on
  dC), then IPOPT from the ``--starts`` worst samples (default 1000): wall time and peak RSS
  (this process, and each worker), in-process and on the cluster;
* the command ``pcbf-certify MODEL --accept statistical --samples N --starts S --workers W``
  end to end (exit code, verdict, wall time).

Each measurement runs in a fresh Python process, so its peak RSS is its own.

    .venv/bin/python -m benchmarks.bench_statistical                     # the full run (tens of minutes)
    .venv/bin/python -m benchmarks.bench_statistical --samples 200000 --starts 50 --out /tmp/b   # a quick look
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.machine import machine, machine_line
from certify.certification import MAX_SAMPLES, MAX_STARTS
from certify.cluster import ClusterSpec, open_session, run_tasks
from certify.evaluator import FastEvaluator
from certify.grid import sampling_box
from certify.statistical import MIN_SAMPLES, StatisticalConfig, nlp_from_worst, statistical_check
from pcbf_verify.app.cluster_args import MAX_LOCAL_WORKERS
from pcbf_verify.app.common import ArgumentParser, int_at_least, run_guarded
from pcbf_verify.checkpoint import load_model

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "benchmarks" / "models" / "quadrotor_quick.pt"
THROUGHPUT_POINTS = 1 << 20  # points of the throughput measurement
TASK_POINTS = 1 << 16  # points per throughput task (and per evaluation call in-process)


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _throughput_task(barrier, item: tuple) -> int:
    """Draw ``count`` points of the sampling box and evaluate the full condition at all of them (a task)."""
    seed, count = item
    lo, hi = sampling_box(barrier)
    x = lo + (hi - lo) * np.random.default_rng(seed).random((count, barrier.system.n))
    FastEvaluator(barrier, threads=1).evaluate(x, keep=())
    return count


def _throughput(barrier, session) -> dict:
    """Samples/s of the full condition (16 vertices) after one warm-up task per worker."""
    if session is None:
        lo, hi = sampling_box(barrier)
        evaluator = FastEvaluator(barrier)
        rng = np.random.default_rng(0)
        evaluator.evaluate(lo + (hi - lo) * rng.random((TASK_POINTS, lo.size)), keep=())
        start = time.perf_counter()
        for _ in range(THROUGHPUT_POINTS // TASK_POINTS):
            evaluator.evaluate(lo + (hi - lo) * rng.random((TASK_POINTS, lo.size)), keep=())
        seconds = time.perf_counter() - start
    else:
        run_tasks(session, _throughput_task, barrier, [(i, TASK_POINTS) for i in range(2 * session.workers)])
        start = time.perf_counter()
        run_tasks(session, _throughput_task, barrier, [(i, TASK_POINTS) for i in range(THROUGHPUT_POINTS // TASK_POINTS)])
        seconds = time.perf_counter() - start
    return {"points": THROUGHPUT_POINTS, "seconds": seconds, "samples_per_second": THROUGHPUT_POINTS / seconds,
            "vertices": int(len(barrier.system.inputs.vertices))}


def _statistical(barrier, session, samples: int, starts: int) -> dict:
    """The statistical check (N samples of C, N/10 on dC), then IPOPT from its ``starts`` worst samples."""
    config = StatisticalConfig(nlp_starts=int(starts), session=session)
    start = time.perf_counter()
    check = statistical_check(barrier, samples=samples, config=config)
    seconds = time.perf_counter() - start
    f = check.figures
    row = {"status": check.status, "summary": check.summary, "seconds": seconds,
           "samples": f["samples"], "drawn": f["drawn"], "acceptance": f["acceptance"], "violations": f["violations"],
           "tasks": f["execution"]["tasks"], "boundary": {k: f["boundary"][k] for k in (
               "samples", "start_draws", "violations", "h_theta_max", "min_margin", "tasks", "seconds")},
           "min_margin": f["min_margin"], "counterexamples": len(check.counterexamples),
           "samples_per_second": f["samples"] / seconds}
    nlp = f.get("nlp") or {}
    if not nlp.get("starts") and starts:
        # A sample refuted the barrier, so the check skipped IPOPT; the starts it would make are timed here.
        start = time.perf_counter()
        nlp, _ = nlp_from_worst(barrier, check.artifacts["worst_x"], check.artifacts["worst_c"], 0.0, 0, config)
        nlp = dict(nlp, wall_seconds=time.perf_counter() - start, run_after_refutation=True)
    row["nlp"] = {k: nlp.get(k) for k in ("starts", "tasks", "failed_solves", "candidates", "rechecked", "best_t",
                                          "wall_seconds", "run_after_refutation")}
    return row


def one(mode: str, model: str, samples: int, starts: int, workers: int) -> dict:
    """One measurement in this process: ``throughput`` or ``statistical``, in-process (workers 0) or on a cluster."""
    barrier = load_model(model).barrier
    spec = ClusterSpec(workers=workers) if workers else None
    with open_session(spec) as session:
        row = _throughput(barrier, session) if mode == "throughput" else _statistical(barrier, session, samples, starts)
        row["peak_rss_mb"] = _peak_mb()
        if session is not None:
            peaks = session.client.run(_peak_mb)
            row["worker_peak_rss_mb"] = sorted(round(v, 1) for v in peaks.values())
    row.update(mode=mode, where=f"{workers} workers" if workers else "in-process")
    return row


def _subprocess(args: list[str]) -> dict:
    out = subprocess.run([sys.executable, "-m", "benchmarks.bench_statistical", *args], cwd=ROOT, check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _cli(model: str, samples: int, starts: int, workers: int) -> dict:
    cmd = [str(Path(sys.executable).with_name("pcbf-certify")), model, "--accept", "statistical", "--samples",
           str(samples), "--starts", str(starts), "--workers", str(workers), "--json", "--quiet", "--out",
           "/tmp/pcbf-bench-statistical-report"]
    start = time.perf_counter()
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    cert = json.loads(run.stdout) if run.stdout.strip() else {}
    checks = {c["name"]: c["status"] for c in cert.get("checks", [])}
    return {"mode": "cli", "command": " ".join(["pcbf-certify", *cmd[1:]]), "exit_code": run.returncode,
            "verdict": cert.get("verdict"), "checks": checks, "seconds": seconds,
            "counterexamples": len(cert.get("counterexamples", []))}


def _shown(model: str) -> str:
    """The model's path relative to the repository where it lies inside it, else as given."""
    try:
        return str(Path(model).resolve().relative_to(ROOT))
    except ValueError:
        return model


def _markdown(info: dict, rows: list[dict], args) -> str:
    lines = ["# Statistical check at 12-D scale (quadrotor, 16 input vertices)", "",
             f"Machine: {machine_line(info)}. Model: `{_shown(args.model)}`. "
             f"Command: `.venv/bin/python -m benchmarks.bench_statistical --samples {args.samples} --starts "
             f"{args.starts} --workers {args.workers}`.", "",
             "## Throughput of the full condition (h_theta, grad, f, g, 16 vertices at every point)", "",
             "| where | points | seconds | samples/s | peak RSS (MB) |", "|---|---|---|---|---|"]
    for r in rows:
        if r["mode"] == "throughput":
            rss = f"{r['peak_rss_mb']:.0f}" + (f" + workers {r['worker_peak_rss_mb']}" if "worker_peak_rss_mb" in r else "")
            lines.append(f"| {r['where']} | {r['points']} | {r['seconds']:.2f} | {r['samples_per_second']:,.0f} | {rss} |")
    lines += ["", f"## The statistical check: N = {args.samples} samples of C, N/10 on dC, {args.starts} IPOPT starts",
              "", "| where | status | wall s (samples) | samples/s of C | draws | acceptance | boundary s | "
              "IPOPT wall s | peak RSS (MB) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["mode"] == "statistical":
            rss = f"{r['peak_rss_mb']:.0f}" + (f" + workers {r['worker_peak_rss_mb']}" if "worker_peak_rss_mb" in r else "")
            nlp = r["nlp"]
            ipopt = f"{nlp['wall_seconds']:.1f}" if nlp.get("wall_seconds") is not None else "in the check"
            lines.append(f"| {r['where']} | {r['status']} | {r['seconds']:.1f} | {r['samples_per_second']:,.0f} | "
                         f"{r['drawn']} | {r['acceptance']:.4f} | {r['boundary']['seconds']:.1f} | {ipopt} | {rss} |")
    for r in rows:
        if r["mode"] == "statistical":
            lines += ["", f"{r['where']}: {r['summary']}; IPOPT: {r['nlp']}"]
        if r["mode"] == "cli":
            lines += ["", "## End to end", "", f"`{r['command']}`: exit {r['exit_code']}, verdict {r['verdict']}, "
                      f"checks {r['checks']}, {r['counterexamples']} counterexamples, {r['seconds']:.1f} s wall."]
    lines += ["", "The quick model is not a valid barrier (training quality is separate work): the samples find "
              "violations, so the check is failed and the verdict refuted; the samples are still all drawn and "
              "evaluated, and the IPOPT starts the check then skips are timed separately (`run_after_refutation`).",
              "Memory stays bounded: each task holds one batch of 65 536 points, never the N samples.", ""]
    return "\n".join(lines)


def main() -> None:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=str(MODEL))
    # As pcbf-certify takes them (its run is the last row), and a local cluster no larger than it starts.
    p.add_argument("--samples", type=int_at_least(MIN_SAMPLES, MAX_SAMPLES), default=10_000_000)
    p.add_argument("--starts", type=int_at_least(0, MAX_STARTS), default=1000)
    p.add_argument("--workers", type=int_at_least(1, MAX_LOCAL_WORKERS), default=2)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    p.add_argument("--one", choices=["throughput", "statistical"], help=argparse.SUPPRESS)
    p.add_argument("--one-workers", type=int_at_least(0, MAX_LOCAL_WORKERS), default=0, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        print(json.dumps(one(args.one, args.model, args.samples, args.starts, args.one_workers)))
        return
    load_model(args.model)  # a bad model file is one line here, not a failed measurement process
    info = machine()
    common = ["--model", args.model, "--samples", str(args.samples), "--starts", str(args.starts)]
    rows = []
    for mode in ("throughput", "statistical"):
        for workers in (0, args.workers):
            rows.append(_subprocess([*common, "--one", mode, "--one-workers", str(workers)]))
            print(json.dumps(rows[-1]), flush=True)
    rows.append(_cli(args.model, args.samples, args.starts, args.workers))
    print(json.dumps(rows[-1]), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "statistical.json").write_text(json.dumps({"machine": info, "rows": rows}, indent=2))
    (out / "statistical.md").write_text(_markdown(info, rows, args))
    print(_markdown(info, rows, args))


if __name__ == "__main__":
    raise SystemExit(run_guarded("bench_statistical", lambda: main() or 0))
