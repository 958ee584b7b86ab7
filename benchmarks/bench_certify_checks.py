"""Benchmark of the certifier's numeric checks: grid-check throughput and IPOPT time per start.

Run: python benchmarks/bench_certify_checks.py [--points 1000000] [--starts 100] [--grid-only]
     [--baseline-rev REV] [--out benchmarks/results/certify_checks.json]

The headline number is ``grid_check_evals_per_s``: grid points per wall second of the whole
``grid_check`` (points, h, network, condition, areas, kernel coverage, clusters, seeds, re-check).
A point counts once its verdict is exact in float64: outside C because h < 0 (h_theta <= h), outside
C because h_theta < 0, or c computed.  CPU seconds of the process are recorded beside wall seconds:
they stay meaningful on a machine shared with other jobs, where wall time is not.  Prints one JSON
object; with --out it also writes a Markdown table beside the JSON.
"""

from __future__ import annotations

import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.machine import machine  # noqa: E402
from certify.certification import MAX_GRID, MAX_STARTS  # noqa: E402
from certify.falsify import falsify  # noqa: E402
from certify.grid import FastEvaluator, grid_check  # noqa: E402
from pcbf_verify import NeuralBarrier, get_system  # noqa: E402
from pcbf_verify.app.common import ArgumentParser, int_at_least, run_guarded  # noqa: E402
from pcbf_verify.checkpoint import load_model  # noqa: E402
from pcbf_verify.errors import InputError  # noqa: E402


def _best_of(fn, repeats: int) -> tuple[float, float]:
    """The fastest of ``repeats`` runs of fn: (wall seconds, CPU seconds of this process) of that run."""
    times = []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    return min(times)


def _baseline_grid_check(rev: str):
    """grid_check as it was at git revision ``rev``, imported from a temporary copy of certify/grid.py."""
    try:
        source = subprocess.run(["git", "show", f"{rev}:certify/grid.py"], cwd=ROOT, check=True, capture_output=True,
                                text=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        why = exc.stderr.strip() if isinstance(exc, subprocess.CalledProcessError) and exc.stderr else str(exc)
        raise InputError(f"--baseline-rev {rev}: cannot read certify/grid.py there ({why})") from None
    folder = Path(tempfile.mkdtemp())
    path = folder / "grid_baseline.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("grid_baseline", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.grid_check


def _models(name: str, random_only: bool) -> list[tuple[str, NeuralBarrier]]:
    """The committed trained model of the system (reports/<name>/model.pt) if any, and a random 2x32 tanh network."""
    system = get_system(name)
    models = []
    path = ROOT / "reports" / name / "model.pt"
    if path.exists() and not random_only:
        models.append((f"trained ({path.relative_to(ROOT)})", load_model(path).barrier))
    torch.manual_seed(0)
    models.append(("random init, seed 0", NeuralBarrier(system, hidden=(32, 32))))
    return models


def _grid_case(barrier: NeuralBarrier, points: int, repeats: int, baseline) -> dict:
    """Whole-grid-check timings (2-D: resolution sqrt(points); else Sobol points) and how much work the points needed."""
    n = barrier.system.n
    kwargs = {"resolution": int(round(np.sqrt(points)))} if n == 2 else {"max_points": points}
    grid_check(barrier, **({"resolution": 100} if n == 2 else {"max_points": 4096}))  # warm-up: caches, thread pools
    result = grid_check(barrier, **kwargs)
    total = result.figures["points"]
    wall, cpu = _best_of(lambda: grid_check(barrier, **kwargs), repeats)
    work = result.figures["evaluations"]
    case = {
        "grid_points": total,
        "grid_check_seconds": wall,
        "grid_check_cpu_seconds": cpu,
        "grid_check_evals_per_s": total / wall,
        "grid_check_evals_per_cpu_s": total / cpu,
        "fraction_outside_by_h": work["outside_by_h"] / total,
        "fraction_network": work["network"] / total,
        "fraction_condition": work["condition"] / total,
        "fraction_in_C": result.figures["points_in_C"] / total,
        "grid_status": result.status,
    }
    if baseline is not None:
        baseline(barrier, **({"resolution": 100} if n == 2 else {"max_points": 4096}))
        b_wall, b_cpu = _best_of(lambda: baseline(barrier, **kwargs), repeats)
        case.update({"baseline_grid_check_seconds": b_wall, "baseline_grid_check_cpu_seconds": b_cpu,
                     "baseline_grid_check_evals_per_s": total / b_wall, "baseline_grid_check_evals_per_cpu_s": total / b_cpu})
    return case


def _markdown(results: dict, command: str) -> str:
    """The results as a Markdown page: machine, command, one row per system and model."""
    m = results["machine"]
    lines = [
        "# Certifier checks: grid-check throughput and IPOPT time per start",
        "",
        f"Command: `{command}` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, torch {torch.__version__}, "
        f"torch threads outside the grid: {torch.get_num_threads()}; load average (1, 5, 15 min) at start "
        f"{m['load_average_start']}, at the end {m['load_average_end']} (shared machine: a load above the core "
        "count inflates wall times; CPU seconds are the steadier figure).",
        "",
        "Grid check = the whole `grid_check` call, best of the repeats; a point counts once its verdict is exact in "
        "float64 (outside C by h < 0, outside C by h_theta < 0, or c computed). Fractions say how many points needed "
        "the network and how many the full condition (Jacobian, f, g).",
        "",
        "| system | model | points | grid check s | evals/s (wall) | evals/CPU-s | network | condition | in C |"
        + (" baseline evals/s (wall) | baseline evals/CPU-s |" if any("baseline_grid_check_seconds" in c for c in results["cases"]) else ""),
        "|---|---|---|---|---|---|---|---|---|" + ("---|---|" if any("baseline_grid_check_seconds" in c for c in results["cases"]) else ""),
    ]
    for c in results["cases"]:
        row = (f"| {c['system']} | {c['model']} | {c['grid_points']} | {c['grid_check_seconds']:.3f} | "
               f"{c['grid_check_evals_per_s']:.3g} | {c['grid_check_evals_per_cpu_s']:.3g} | {c['fraction_network']:.1%} | "
               f"{c['fraction_condition']:.1%} | {c['fraction_in_C']:.1%} |")
        if "baseline_grid_check_seconds" in c:
            row += f" {c['baseline_grid_check_evals_per_s']:.3g} | {c['baseline_grid_check_evals_per_cpu_s']:.3g} |"
        lines.append(row)
    if results.get("baseline_rev"):
        lines += ["", f"Baseline: `certify/grid.py` at git revision `{results['baseline_rev']}`, timed in the same run on "
                  "the same models (same load)."]
    nlp = [c for c in results["cases"] if "nlp_seconds_per_start" in c]
    if nlp:
        lines += ["", "| system | model | IPOPT starts | s per start | failed solves | build s | s with cached solver |",
                  "|---|---|---|---|---|---|---|"]
        for c in nlp:
            lines.append(f"| {c['system']} | {c['model']} | {c['nlp_starts']} | {c['nlp_seconds_per_start']:.4f} | "
                         f"{c['nlp_failed_solves']} | {c['nlp_build_seconds']:.2f} | {c['nlp_seconds_cached_solver']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark and return the results dictionary."""
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    # The points are held at once (pcbf-certify's grid holds at most MAX_GRID^2); the NLP figures need a start.
    parser.add_argument("--points", type=int_at_least(1, MAX_GRID**2), default=1_000_000)
    parser.add_argument("--starts", type=int_at_least(1, MAX_STARTS), default=100)
    parser.add_argument("--repeats", type=int_at_least(1), default=3)
    parser.add_argument("--systems", default="double_integrator,inverted_pendulum,pendulum_lqr,quadrotor")
    parser.add_argument("--random-only", action="store_true", help="skip the committed trained models")
    parser.add_argument("--grid-only", action="store_true", help="skip the full-path, torch and IPOPT timings")
    parser.add_argument("--baseline-rev", help="also time grid_check of certify/grid.py at this git revision")
    parser.add_argument("--out", type=Path, help="write the JSON here and a Markdown table beside it")
    args = parser.parse_args(argv)

    info = machine()
    info["load_average_start"] = [round(v, 2) for v in os.getloadavg()]
    info["platform"] = platform.platform()
    baseline = _baseline_grid_check(args.baseline_rev) if args.baseline_rev else None
    results: dict = {"machine": info, "baseline_rev": args.baseline_rev, "cases": []}
    for name in args.systems.split(","):
        system = get_system(name)
        for label, barrier in _models(name, args.random_only):
            case = {"system": name, "model": label, "hidden": list(barrier.hidden), "activation": barrier.activation}
            case.update(_grid_case(barrier, args.points, args.repeats, baseline))
            if not args.grid_only:
                x = system.sample_box(np.random.default_rng(0), args.points)
                for threads in (1, 2):
                    ev = FastEvaluator(barrier, threads=threads)
                    seconds, cpu = _best_of(lambda ev=ev, x=x: ev.evaluate(x, keep=("h_theta",)), args.repeats)
                    # The full path: c at every point, as falsification and the statistical check use it.
                    case[f"full_path_evals_per_s_{threads}_threads"] = args.points / seconds
                    case[f"full_path_evals_per_cpu_s_{threads}_threads"] = args.points / cpu
                n_torch = min(args.points, 200_000)
                seconds, cpu = _best_of(lambda b=barrier, xs=x[:n_torch]: b.evaluate(xs), 1)
                case["torch_evaluate_evals_per_s"] = n_torch / seconds
                case["torch_evaluate_evals_per_cpu_s"] = n_torch / cpu
                seeds = grid_check(barrier, resolution=200).artifacts["seed_points"] if system.n == 2 else None
                t0 = time.perf_counter()
                nlp = falsify(barrier, starts=args.starts, seed_points=seeds)
                case["nlp_seconds"] = time.perf_counter() - t0
                case["nlp_starts"] = nlp.figures["starts"]
                case["nlp_build_seconds"] = nlp.figures["build_seconds"]
                case["nlp_seconds_per_start"] = nlp.figures["seconds_per_start"]
                case["nlp_failed_solves"] = nlp.figures["failed_solves"]
                # Second run: the solver is cached, so this is the cost for new weights of the same architecture.
                barrier2 = NeuralBarrier(system, hidden=barrier.hidden)
                t0 = time.perf_counter()
                falsify(barrier2, starts=args.starts)
                case["nlp_seconds_cached_solver"] = time.perf_counter() - t0
            results["cases"].append(case)
            print(json.dumps(case), file=sys.stderr)
    info["load_average_end"] = [round(v, 2) for v in os.getloadavg()]
    text = json.dumps(results, indent=2)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
        command = "python benchmarks/bench_certify_checks.py " + " ".join(argv if argv is not None else sys.argv[1:])
        args.out.with_suffix(".md").write_text(_markdown(results, command.strip()))
    print(text)
    return results


def _cli() -> int:
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(run_guarded("bench_certify_checks", _cli))
