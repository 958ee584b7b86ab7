"""How much of the Dubins car's viability kernel the union of its one-turn-direction kernels holds.

A barrier made of pieces (the union of control-invariant sets is control invariant) could give
each piece one turning direction: the car restricted to u in [0, u_max] (left turns) or
[-u_max, 0] (right turns).  This computes the three HJ kernels on the same grid (41^3 by default,
the loop's) and counts grid nodes: how much of K the union K_left | K_right holds.

    .venv/bin/python -m benchmarks.dubins_pieces
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from benchmarks.machine import machine, machine_line, write_results
from pcbf_verify.groundtruth.hj import hj_ground_truth
from pcbf_verify.systems import get_system
from pcbf_verify.systems.base import InputPolytope


def pieces(u_max: float = 1.0) -> dict:
    full = get_system("dubins_car", {"u_max": u_max})
    return {
        "full": full,
        "left": replace(full, name="dubins_car_left", inputs=InputPolytope.box([0.0], [u_max])),
        "right": replace(full, name="dubins_car_right", inputs=InputPolytope.box([-u_max], [0.0])),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolution", type=int, default=41)
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args()
    info = machine()
    kernels, rows = {}, []
    for name, system in pieces().items():
        start = time.perf_counter()
        gt = hj_ground_truth(system, resolution=(args.resolution,) * 3, progress=False)
        kernels[name] = gt.values >= 0
        rows.append({"piece": name, "nodes_in_kernel": int(kernels[name].sum()), "converged": gt.info.get("converged"),
                     "seconds": round(time.perf_counter() - start, 1)})
    K, union = kernels["full"], kernels["left"] | kernels["right"]
    share = float((union & K).sum() / K.sum())
    outside = int((union & ~K).sum())
    text = "\n".join([
        f"# The Dubins car's kernel and its one-direction pieces ({machine_line(info)})", "",
        f"HJ kernels on {args.resolution}³ grids (`benchmarks/dubins_pieces.py`; seconds include a cache read when "
        "the kernel was solved before).", "",
        "| inputs | kernel nodes | converged | seconds |", "|---|---|---|---|",
        *[f"| {r['piece']} | {r['nodes_in_kernel']} | {r['converged']} | {r['seconds']} |" for r in rows], "",
        f"K_left ∪ K_right holds **{100 * share:.1f} %** of K's nodes ({outside} union nodes lie outside K: "
        "the grid's dissipation differs between the three solves).", ""])
    rows.append({"union_share_of_kernel": share, "union_nodes_outside_kernel": outside})
    write_results(args.out, "dubins_pieces", info, rows, text)


if __name__ == "__main__":
    main()
