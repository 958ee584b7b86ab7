"""The 12-state quadrotor trained with the defaults: time, peak memory, C's share of S, the flight's start and goal.

`pcbf-train quadrotor -o MODEL` as a user runs it (training alone, no loop), then, on the model file it wrote:
C's share of 200 000 uniform samples of S, the violating share of C and the smallest c on those samples, the share of the
obstacle flight's start region (hovering states, pcbf_verify.filters.flight.Flight) inside C and h_theta at its
goal.  The training's peak RSS is the child process's (resource.getrusage of the children).

    .venv/bin/python -m benchmarks.bench_quadrotor_train --gammas 1 rate
"""

from __future__ import annotations

import argparse
import math
import resource
import subprocess
import time
from pathlib import Path

import numpy as np

from benchmarks.machine import machine, machine_line, write_results
from certify.required import prove_required
from learner.rate import safe_samples
from pcbf_verify.app.common import ArgumentParser, int_at_least, run_guarded
from pcbf_verify.app.train_cmd import SEED_MAX
from pcbf_verify.checkpoint import load_model
from pcbf_verify.filters.flight import Flight
from pcbf_verify.ops.network import OUTPUTS

ROOT = Path(__file__).resolve().parent.parent


def quality(barrier, samples: int = 200_000, starts: int = 2000, seed: int = 1) -> dict:
    """C's share of S, the violating share of C and min c, the start region's share in C, h_theta at the goal, and
    whether interval bounds prove the system's required states (start region and goal cube) inside C."""
    system = barrier.system
    rng = np.random.default_rng(seed)
    x = safe_samples(system, samples, seed)  # uniform on S (S is under 1 % of X: uniform samples of X hold few of C)
    ev = barrier.evaluate(x)
    in_s, in_c = system.h_values(x) >= 0, ev["h_theta"] >= 0
    flight = Flight()
    lo, hi = np.array(flight.start_lo), np.array(flight.start_hi)
    hover = np.zeros((starts, system.n))
    hover[:, :3] = lo + (hi - lo) * rng.random((starts, 3))
    goal = np.zeros((1, system.n))
    goal[0, :3] = flight.goal
    return {"samples_of_S": int(in_s.sum()), "C_share_of_S": float(in_c.sum() / max(in_s.sum(), 1)),
            "violating_share_of_C": float(np.mean(ev["c"][in_c] < 0)) if in_c.any() else None,
            "min_c": float(ev["c"][in_c].min()) if in_c.any() else None,
            "start_region_in_C": float(np.mean(barrier.evaluate(hover)["h_theta"] >= 0)),
            "h_theta_at_goal": float(barrier.evaluate(goal)["h_theta"][0]),
            "required_states": prove_required(barrier).status if system.required else "none",
            "gamma": float(barrier.alpha.gamma)}


def run(gamma: str, folder: Path, seed: int, output_layer: str | None = None) -> dict:
    layer = f"-{output_layer}" if output_layer else ""
    model = folder / f"quadrotor-gamma-{gamma}{layer}-seed{seed}.pt"
    command = [str(ROOT / ".venv" / "bin" / "pcbf-train"), "quadrotor", "--seed", str(seed), "-o", str(model), "--quiet"]
    command += [] if gamma == "default" else ["--gamma", gamma]
    command += ["--output-layer", output_layer] if output_layer else []
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB on Linux; the largest child so far
    row = {"command": " ".join(command[1:]).replace(str(ROOT) + "/", ""), "exit_code": proc.returncode,
           "seconds": round(seconds, 1), "peak_rss_mb": round(peak / 1024, 1) if peak > before else None}
    if proc.returncode != 0 or not model.exists():
        return {**row, "error": proc.stderr.strip()[-300:]}
    return {**row, "model": str(model)}


def _markdown(info: dict, rows: list) -> str:
    lines = ["# The quadrotor trained with `pcbf-train quadrotor` (training alone)", "",
             f"Machine: {machine_line(info)}. Written by `benchmarks/bench_quadrotor_train.py`; one run after another.",
             "Shares on 200 000 uniform samples of S and 2000 hovering starts of the flight's start region; peak RSS is the",
             "largest child's so far (a later row shows — when it did not exceed an earlier one).",
             "", "| command | γ | seconds | peak RSS | C / S | violating share of C | min c | start region in C | "
             "h_θ at the goal | required states in C (proof) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| `{r['command']}` | — | {r['seconds']} | — | failed: {r['error']} | | | | | |")
            continue
        rss = "—" if r["peak_rss_mb"] is None else f"{r['peak_rss_mb']} MB"
        lines.append(f"| `{r['command']}` | {r['gamma']:g} | {r['seconds']} | {rss} | {100 * r['C_share_of_S']:.1f} % | "
                     f"{100 * r['violating_share_of_C']:.2f} % | {r['min_c']:.3f} | {100 * r['start_region_in_C']:.0f} % | "
                     f"{r['h_theta_at_goal']:+.3f} | {r.get('required_states', '—')} |")
    return "\n".join(lines) + "\n"


def _gamma(text: str) -> str:
    """'default', 'rate' or a finite number > 0, as given (it goes into the command and the file name)."""
    if text in ("default", "rate"):
        return text
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected 'default', 'rate' or a finite number > 0, got {text!r}")
    return text


def main() -> None:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gammas", nargs="+", type=_gamma, default=["default"], help="'default', a number, or 'rate'")
    p.add_argument("--seed", type=int_at_least(0, SEED_MAX), default=0)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    p.add_argument("--models", default="/tmp/pcbf-bench-quadrotor", help="folder for the model files (not committed)")
    p.add_argument("--output-layer", choices=list(OUTPUTS), default=None,
                   help="pass pcbf-train's --output-layer (default: not passed, pcbf-train's default)")
    args = p.parse_args()
    info = machine()
    folder = Path(args.models)
    folder.mkdir(parents=True, exist_ok=True)
    # Every training first: a child forked after quality() had grown this process would inherit its peak RSS.
    rows = [run(g, folder, args.seed, args.output_layer) for g in args.gammas]
    rows = [r if "error" in r else {**r, **quality(load_model(Path(r.pop("model"))).barrier)} for r in rows]
    write_results(args.out, "quadrotor_train", info, rows, _markdown(info, rows))


if __name__ == "__main__":
    raise SystemExit(run_guarded("bench_quadrotor_train", lambda: main() or 0))
