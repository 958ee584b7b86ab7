"""Benchmark of the certifier's numeric checks: grid evaluations per second and IPOPT time per start.

Run: python benchmarks/bench_certify_checks.py [--points 1000000] [--starts 100] [--out results.json]
Prints one JSON object; the machine is recorded beside the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from certify.falsify import falsify  # noqa: E402
from certify.grid import FastEvaluator, grid_check  # noqa: E402
from pcbf_verify import NeuralBarrier, get_system  # noqa: E402


def _best_of(fn, repeats: int) -> tuple[float, float]:
    """The fastest of ``repeats`` runs of fn: (wall seconds, CPU seconds of this process).

    CPU seconds stay meaningful on a machine shared with other jobs, where wall time is not.
    """
    times = []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    return min(times)


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark and return the results dictionary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--starts", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--systems", default="double_integrator,pendulum_lqr,quadrotor")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)

    torch.manual_seed(0)
    results: dict = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version(),
                    "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
        "cases": [],
    }
    parser_systems = args.systems.split(",")
    for name, hidden in [(s, (32, 32)) for s in parser_systems]:
        system = get_system(name)
        barrier = NeuralBarrier(system, hidden=hidden)
        x = system.sample_box(np.random.default_rng(0), args.points)
        case = {"system": name, "hidden": list(hidden), "points": args.points}
        for threads in (1, 2):
            ev = FastEvaluator(barrier, threads=threads)
            seconds, cpu = _best_of(lambda ev=ev, x=x: ev.evaluate(x, keep=("h_theta",)), args.repeats)
            case[f"grid_evals_per_s_{threads}_threads"] = args.points / seconds
            case[f"grid_evals_per_cpu_s_{threads}_threads"] = args.points / cpu
        n_torch = min(args.points, 200_000)
        seconds, cpu = _best_of(lambda b=barrier, xs=x[:n_torch]: b.evaluate(xs), 1)
        case["torch_evaluate_evals_per_s"] = n_torch / seconds
        case["torch_evaluate_evals_per_cpu_s"] = n_torch / cpu
        if system.n == 2:
            t0 = time.perf_counter()
            grid = grid_check(barrier, resolution=int(round(np.sqrt(args.points))))
            case["grid_check_seconds"] = time.perf_counter() - t0
            seeds = grid.artifacts["seed_points"]
        else:
            seeds = None
        t0 = time.perf_counter()
        nlp = falsify(barrier, starts=args.starts, seed_points=seeds)
        case["nlp_seconds"] = time.perf_counter() - t0
        case["nlp_starts"] = nlp.figures["starts"]
        case["nlp_build_seconds"] = nlp.figures["build_seconds"]
        case["nlp_seconds_per_start"] = nlp.figures["seconds_per_start"]
        case["nlp_failed_solves"] = nlp.figures["failed_solves"]
        # Second run: the solver is cached, so this is the cost for new weights of the same architecture.
        barrier2 = NeuralBarrier(system, hidden=hidden)
        t0 = time.perf_counter()
        falsify(barrier2, starts=args.starts)
        case["nlp_seconds_cached_solver"] = time.perf_counter() - t0
        results["cases"].append(case)
        print(json.dumps(case), file=sys.stderr)
    text = json.dumps(results, indent=2)
    if args.out:
        args.out.write_text(text + "\n")
    print(text)
    return results


if __name__ == "__main__":
    main()
