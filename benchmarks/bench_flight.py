"""The quadrotor's obstacle flight (issue 14, the PCBF slides' last figures) on a trained model, whatever its verdict.

``pcbf-certify`` adds the flight to a report only for a certified barrier (a simulation cannot stand in for a
certificate).  This benchmark runs the same study (pcbf_verify.filters.flight.flight_study: hovering starts in
the start region and in C, the cascade controller flying through the obstacle to the goal, the CBF-QP over all
four inputs with Clarabel, and the same controller unfiltered) on any quadrotor model file, so the filter's
closed loop and its time per step are measured while no 12-D barrier is certified.  The verdict of the model is
stated beside the numbers: with an uncertified barrier they are evidence about the filter, not about safety.

    .venv/bin/python -m benchmarks.bench_flight --model reports/quadrotor/model.pt
"""

from __future__ import annotations

import json
import resource
import sys
import time
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")

from benchmarks.bench_quadrotor_train import quality  # noqa: E402
from benchmarks.machine import machine, machine_line, num, write_results  # noqa: E402
from pcbf_verify.app.common import ArgumentParser, int_at_least, run_guarded  # noqa: E402
from pcbf_verify.checkpoint import atomic_write_bytes, load_model  # noqa: E402
from pcbf_verify.filters.flight import flight_plot, flight_study  # noqa: E402


def verdict_of(model_path: Path) -> str:
    """The verdict of the certificate.json next to the model (a report folder), else 'not checked here'."""
    cert = model_path.parent / "certificate.json"
    if cert.exists():
        data = json.loads(cert.read_text())
        return f"{data.get('verdict')}{' (' + data['level'] + ')' if data.get('level') else ''}"
    return "not checked here"


MAX_STARTS = 10_000  # each start is two closed-loop flights with a QP per step: more is days


def main(argv: list[str] | None = None) -> int:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="reports/quadrotor/model.pt")
    p.add_argument("--starts", type=int_at_least(1, MAX_STARTS), default=100,
                   help=f"hovering starts (default 100, at most {MAX_STARTS}: each is flown twice, one after another)")
    p.add_argument("--seed", type=int_at_least(0), default=0)
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args(argv)
    info = machine()
    model_path = Path(args.model)
    barrier = load_model(model_path).barrier
    sets = quality(barrier)  # C's share of S, the start region's share in C, h_theta at the goal
    t0 = time.perf_counter()
    entry, runs = flight_study(barrier, count=args.starts, seed=args.seed)
    seconds = time.perf_counter() - t0
    fig = flight_plot(runs, entry)()
    figure = Path(args.out) / "flight.png"
    figure.parent.mkdir(parents=True, exist_ok=True)

    def write(handle):
        fig.savefig(handle, format="png", dpi=130)

    atomic_write_bytes(figure, write)
    outcome = entry["flight"]["outcome"]
    rows = []
    for row in entry["rows"]:
        key = row["filter"]
        rows.append({"filter": key, "trajectories": row["trajectories"], **outcome[key],
                     "left_C": row["left_C"], "min_h_theta": row["min_h_theta"], "tolerance_C": row["tolerance_C"],
                     "steps_infeasible_in_C": row["steps_infeasible_in_C"],
                     "mean_step_ms": row["mean_step_ms"], "max_step_ms": row["max_step_ms"]})
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    verdict = verdict_of(model_path)
    lines = [f"# The quadrotor's obstacle flight ({machine_line(info)})", "",
             f"`python -m benchmarks.bench_flight {' '.join(sys.argv[1:] if argv is None else argv)}`: model "
             f"`{model_path}` (its certificate: **{verdict}**), {args.starts} hovering starts uniform in the start "
             f"region and in C (seed {args.seed}), {entry['t_final']:g} s at dt = {runs[0].figures['dt']:g} s, "
             f"{seconds:.1f} s in all, peak RSS {peak:.0f} MB. The model's C holds {100 * sets['C_share_of_S']:.1f} % "
             f"of {sets['samples_of_S']} uniform samples of S ({100 * (sets['violating_share_of_C'] or 0):.2f} % of "
             f"them violating), {100 * sets['start_region_in_C']:.0f} % of 2000 hovering states of the start region, "
             f"and h_θ = {sets['h_theta_at_goal']:+.3f} at the goal (hovering).", "",
             "| filter | collisions | min distance to the obstacle (m) | reached the goal | left C (share of runs) | "
             "min h_θ | steps infeasible in C | ms per step (mean / max) |",
             "|---|---|---|---|---|---|---|---|"]
    def lowest(run) -> str:
        # h_theta is -inf outside X (the barrier is defined on X only): a flight that left X says so, not "—".
        v = run.figures.get("min_h_theta")
        return "—" if v is None or np.isnan(v) else ("−∞ (left X)" if np.isneginf(v) else format(v, ".3g"))

    for r, run in zip(rows, runs):
        lines.append(f"| {r['filter']} | {r['collisions']} of {r['trajectories']} | {num(r['min_distance'], '.3f')} | "
                     f"{r['reached_goal']} | {num(r['left_C'], '.3g')} | {lowest(run)} | "
                     f"{num(r['steps_infeasible_in_C'], 'd')} | {num(r['mean_step_ms'], '.2f')} / "
                     f"{num(r['max_step_ms'], '.2f')} |")
    lines += ["", "![the flight: top view and distance to the obstacle](flight.png)", "",
              "A collision is a state inside the slides' obstacle rectangle; \"left C\" counts runs whose h_θ fell "
              "below the stated tolerance (pcbf_verify.filters.simulate). The time per step is the whole filter "
              "step (the QP built and solved by Clarabel, re-checked), one trajectory after another."]
    if not verdict.startswith("certified"):
        lines += ["", f"The barrier is **{verdict}**, so the CBF-QP's constraint is not known to be feasible "
                  "everywhere in C: these runs say how the filter behaved from these starts, not that it is safe."]
    write_results(args.out, "flight", info, [{"model": str(model_path), "verdict": verdict, "seconds": seconds,
                                              "peak_rss_mb": peak, **sets, **r} for r in rows], "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(run_guarded("bench_flight", main))
