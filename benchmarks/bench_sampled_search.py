"""The sampled-data CBF-QP's search over several inputs, against the rule it replaced, on the quadrotor's flights.

Where the filter's sequential QPs find no input, the fifteenth session's convex-concave search
(pcbf_verify.filters.cbf_qp) takes over; before it, the filter applied U's best vertex for min(c_u, psi).  This
benchmark flies the CBF-QP from hovering starts (pcbf_verify.filters.flight), then, at every visited state of C
inside X, asks both rules for an input: how often each finds one meeting c_u >= 0 and psi >= 0, how often the
search finds one the old rule did not (and the reverse), how far from meeting them the applied input is where
neither does, and the search's time per state.

    .venv/bin/python -m benchmarks.bench_sampled_search --model reports/quadrotor/model.pt
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.machine import machine, machine_line, num, write_results
from pcbf_verify.app.common import ArgumentParser, int_at_least, run_guarded
from pcbf_verify.checkpoint import load_model
from pcbf_verify.errors import InputError
from pcbf_verify.filters.cbf_qp import CBFQP, ConcaveSplit
from pcbf_verify.filters.flight import Flight, applies, flight_starts, nominal_controller
from pcbf_verify.filters.simulate import simulate


def vertex_rule(qp: CBFQP, a: float, lg: np.ndarray, psi: ConcaveSplit, u_ref: np.ndarray) -> np.ndarray:
    """The rule before the search: the sequential QPs, else the vertex of U best for min(c_u, psi)."""
    u, met = qp.sequential_qps(a, lg, psi, u_ref)
    if met:
        return u
    return qp.vertices[int(np.argmax([psi.worst(a, lg, v) for v in qp.vertices]))]


def compare(qp: CBFQP, states: np.ndarray, u_des: np.ndarray) -> dict:
    """Both rules at every state; counts, the score min(c_u, psi) where neither meets both, the search's time."""
    _, a, lg, A2, B2, C2 = qp.sampled_data(states)
    old_fail = new_fail = rescued = lost = 0
    scores, seconds = [], []
    for i in range(len(states)):
        psi = ConcaveSplit(A2[i], B2[i], C2[i])
        v = vertex_rule(qp, a[i], lg[i], psi, u_des[i])
        old = qp.meets_sampled(a[i], lg[i], psi, v)
        t0 = time.perf_counter()
        u, mode = qp._solve_sampled(a[i], lg[i], A2[i], B2[i], C2[i], u_des[i])
        seconds.append(time.perf_counter() - t0)
        new = mode != "infeasible"
        old_fail, new_fail = old_fail + (not old), new_fail + (not new)
        rescued, lost = rescued + (new and not old), lost + (old and not new)
        if not (old or new):
            scores.append((psi.worst(a[i], lg[i], v), psi.worst(a[i], lg[i], u)))
    ms = 1e3 * np.array(seconds)
    s = np.array(scores).reshape(-1, 2)
    return {"states_in_C": len(states), "old_rule_none_found": old_fail, "search_none_found": new_fail,
            "found_by_search_only": rescued, "found_by_old_rule_only": lost,
            "median_score_neither_old": float(np.median(s[:, 0])) if len(s) else None,
            "median_score_neither_search": float(np.median(s[:, 1])) if len(s) else None,
            "search_ms_mean": float(ms.mean()) if len(ms) else None, "search_ms_max": float(ms.max()) if len(ms) else None}


def main(argv: list[str] | None = None) -> int:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="reports/quadrotor/model.pt")
    p.add_argument("--flights", type=int_at_least(1, 1000), default=50)
    p.add_argument("--seed", type=int_at_least(0), default=100)
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args(argv)
    info = machine()
    barrier = load_model(Path(args.model)).barrier
    system = barrier.system
    if not applies(system):
        raise InputError(f"the flight's states need the catalog's 12-state quadrotor, not '{system.name}'")
    flight = Flight()
    t0 = time.perf_counter()
    x0 = flight_starts(barrier, args.flights, flight, np.random.default_rng(args.seed))
    qp = CBFQP(barrier, dt=flight.dt, qp_backend="clarabel")
    u_des = nominal_controller(system, flight)
    run = simulate(system, qp, u_des, x0, flight.t_final, dt=flight.dt, name="cbf_qp/flight")
    states = run.x[:, :-1].reshape(-1, system.n)
    inside_x = np.all(np.isfinite(states), axis=1) & np.all((states >= system.lo) & (states <= system.hi), axis=1)
    states = states[inside_x]
    states = states[barrier.h(states) >= 0]
    row = {"model": args.model, "flights": args.flights, "seed": args.seed, **compare(qp, states, u_des(0.0, states)),
           "seconds": time.perf_counter() - t0}
    lines = [f"# The sampled-data filter's search over several inputs ({machine_line(info)})", "",
             f"`python -m benchmarks.bench_sampled_search {' '.join(sys.argv[1:] if argv is None else argv)}`: "
             f"{args.flights} flights of the CBF-QP (seed {args.seed}, the search in the loop), then both rules at "
             f"every visited state of C inside X ({row['seconds']:.1f} s in all).", "",
             "| states of C | no input found: old rule | no input found: search | found by the search only | "
             "found by the old rule only | where neither: median min(c_u, psi), old / search | search ms per state "
             "(mean / max) |", "|---|---|---|---|---|---|---|",
             f"| {row['states_in_C']} | {row['old_rule_none_found']} | {row['search_none_found']} | "
             f"{row['found_by_search_only']} | {row['found_by_old_rule_only']} | "
             f"{num(row['median_score_neither_old'], '.2f')} / {num(row['median_score_neither_search'], '.2f')} | "
             f"{num(row['search_ms_mean'], '.2f')} / {num(row['search_ms_max'], '.2f')} |", "",
             "The old rule is the sequential QPs, then U's best vertex for min(c_u, psi) (the filter before the "
             "fifteenth session); the search is pcbf_verify.filters.cbf_qp's convex-concave procedure after the same "
             "QPs. \"Found\" means an input of U meeting c_u >= 0 and psi >= 0, re-checked exactly."]
    write_results(args.out, "sampled_search", info, [row], "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(run_guarded("bench_sampled_search", main))
