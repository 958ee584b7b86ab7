"""Training benchmark: method (pareto, linear) x sampling (inside, boundary) on the 2-D kernel systems.

Reports wall time, vol(C)/vol(K) (coverage), vol(C \\ K)/vol(K) (leak) against the analytic
viability kernel, and the fraction of a 1000 x 1000 grid of C where c < 0.

Run: python benchmarks/bench_train.py [--systems double_integrator inverted_pendulum] [--out benchmarks/results]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.machine import benchmark_parser, machine, machine_line, write_results  # noqa: E402
from certify.grid import FastEvaluator  # noqa: E402
from learner.train import TrainConfig, Trainer  # noqa: E402
from pcbf_verify import get_system  # noqa: E402
from pcbf_verify.app.common import int_at_least, run_guarded  # noqa: E402
from pcbf_verify.app.train_cmd import SEED_MAX  # noqa: E402


def grid_quality(barrier, resolution: int = 1000) -> dict:
    """Coverage, leak and violating fraction of C on a resolution^2 grid of X."""
    system = barrier.system
    axes = [np.linspace(system.lo[i], system.hi[i], resolution) for i in range(2)]
    P, V = np.meshgrid(*axes, indexing="ij")
    x = np.stack([P.ravel(), V.ravel()], axis=1)
    ev = FastEvaluator(barrier).evaluate(x, keep=("h_theta",))
    in_c = ev["h_theta"] >= 0
    kernel = system.kernel(x)
    k = max(int(kernel.sum()), 1)
    return {
        "coverage": float((in_c & kernel).sum() / k),
        "leak": float((in_c & ~kernel).sum() / k),
        "violating_fraction": float((in_c & (ev["c"] < 0)).sum() / max(int(in_c.sum()), 1)),
        "min_c": float(ev["c"][in_c].min()) if in_c.any() else None,
    }


def run(systems, methods, samplings, seed: int) -> list[dict]:
    rows = []
    for name in systems:
        system = get_system(name)
        for method in methods:
            for sampling in samplings:
                config = TrainConfig(method=method, sampling=sampling, seed=seed)
                start = time.perf_counter()
                trainer = Trainer(system, config)
                trainer.run()
                seconds = time.perf_counter() - start
                row = {"system": name, "method": method, "sampling": sampling, "seconds": seconds, **grid_quality(trainer.barrier)}
                rows.append(row)
                print(json.dumps(row), flush=True)
    return rows


def markdown(rows: list[dict], info: dict) -> str:
    lines = [
        "# Training benchmark",
        "",
        f"Machine: {machine_line(info)}. Command: `python benchmarks/bench_train.py`. Default `TrainConfig` "
        "(1500 iterations, 2048 samples, 2x32 tanh), seed 0, one torch thread. Coverage and leak are against the "
        "analytic viability kernel K; violations are grid points of C (1000 x 1000 over X) with c < 0.",
        "",
        "| system | method | sampling | wall s | vol(C∩K)/vol(K) | vol(C\\K)/vol(K) | grid points of C with c<0 | min c on grid |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        mc = f"{r['min_c']:.4f}" if r["min_c"] is not None else "n/a"
        lines.append(
            f"| {r['system']} | {r['method']} | {r['sampling']} | {r['seconds']:.1f} | {100 * r['coverage']:.2f}% | "
            f"{100 * r['leak']:.3f}% | {100 * r['violating_fraction']:.3f}% | {mc} |"
        )
    lines.append("")
    for name in sorted({r["system"] for r in rows}):
        for method in sorted({r["method"] for r in rows}):
            inside = [r for r in rows if r["system"] == name and r["method"] == method and r["sampling"] == "inside"]
            boundary = [r for r in rows if r["system"] == name and r["method"] == method and r["sampling"] == "boundary"]
            if inside and boundary:
                ratio = boundary[0]["seconds"] / inside[0]["seconds"]
                lines.append(f"- {name}, {method}: boundary sampling took {ratio:.2f}x the time of inside sampling.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = benchmark_parser(__doc__, str(ROOT / "benchmarks" / "results"))
    p.add_argument("--seed", type=int_at_least(0, SEED_MAX), default=0)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    info = machine()
    rows = run(args.systems, args.methods, args.samplings, args.seed)
    write_results(args.out, "train", info, rows, markdown(rows, info))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_guarded("bench_train", main))
