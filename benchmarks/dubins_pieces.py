"""How much of the Dubins car's viability kernel the union of its one-turn-direction kernels holds,
and how much of it the straight-wall lemma leaves to a smooth barrier whose set has no cut.

A barrier made of pieces (the union of control-invariant sets is control invariant) could give
each piece one turning direction: the car restricted to u in [0, u_max] (left turns) or
[-u_max, 0] (right turns).  This computes the three HJ kernels on the same grid (41^3 by default,
the loop's) and counts grid nodes: how much of K the union K_left | K_right holds.

The lemma (docs/training.md, "why 90 % needs a barrier that is not smooth", refuted below): along a straight wall,
a C^1 barrier whose forbidden region is {d < d_b(s, theta)} (d the distance to the wall) needs
|d_b_theta| >= |sin phi| wherever the heading points at the wall (phi its angle from the wall's
tangent), so d_b is monotone over those headings and, averaged along the wall, at least
R (1 - cos phi) for one circulation sense: heading against it, the band
R (1 + cos phi) <= d < R (1 - cos phi) that the kernel keeps (its boundary R (1 - |cos phi|) has a
ridge at the heading straight at the wall) is lost.  Each wall picks its sense; the script counts,
for the best of the 16 choices, the kernel's nodes outside every wall's lost band (the disc's loss
and the corners are left out, so this is an estimate of the ceiling from above, not a proof).

The count holds only for a C without cuts: the lemma's premise that C's boundary near a wall is a graph over the
heading is false for what a smooth barrier can do.  A smooth h - MLP^2 can cut C along a thin band of headings from
each ridge's tip, turning one way on each side of it: reports/lane_keeping/ (the same wall in two states) is
certified at 96.0 % of its kernel, where this count gives 61 % (docs/training.md, "A smooth barrier can cut C").

    .venv/bin/python -m benchmarks.dubins_pieces
"""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

import numpy as np

from benchmarks.machine import machine, machine_line, write_results
from pcbf_verify.app.common import ArgumentParser, int_at_least, run_guarded
from pcbf_verify.groundtruth.grid import MAX_GRID_NODES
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


def wall_lost(axes, arena: float, radius: float, senses) -> np.ndarray:
    """Grid nodes (x, y, theta) in the lost band of some wall, one circulation sense (+1 or -1) per wall."""
    X, Y, T = np.meshgrid(*axes, indexing="ij")
    walls = [(Y, 0.0), (arena - X, -np.pi / 2), (arena - Y, -np.pi), (X, np.pi / 2)]  # bottom, right, top, left
    lost = np.zeros(X.shape, dtype=bool)
    for (distance, offset), sense in zip(walls, senses):
        phi = np.arctan2(np.sin(T + offset), np.cos(T + offset))  # 0: along the wall in the + sense; -pi/2: at it
        if sense < 0:
            phi = -np.pi - phi  # the mirror image: the other circulation sense
        band = (distance >= radius * (1 + np.cos(phi))) & (distance < radius * (1 - np.cos(phi)))
        lost |= (np.sin(phi) < 0) & (np.cos(phi) < 0) & band
    return lost


def wall_ceiling(gt, system) -> dict:
    """The largest share of K's nodes outside the lost bands, over the 16 choices of a sense per wall."""
    axes = list(gt.axes)
    K = gt.values >= 0
    if gt.periodic[2]:  # the closed periodic axis repeats its first slice
        axes[2], K = axes[2][:-1], K[:, :, :-1]
    params = system.params
    radius = params["speed"] / params["u_max"]
    shares = {senses: float((K & ~wall_lost(axes, params["arena"], radius, senses)).sum() / K.sum())
              for senses in itertools.product((1, -1), repeat=4)}
    best = max(shares, key=shares.get)
    return {"smooth_ceiling_share": shares[best], "senses": list(best), "kernel_nodes": int(K.sum()),
            "counter_clockwise_share": shares[(1, 1, 1, 1)], "clockwise_share": shares[(-1, -1, -1, -1)]}


MAX_RESOLUTION = int(MAX_GRID_NODES ** (1 / 3))  # per axis of the 3-D kernel grid (pcbf_verify.groundtruth.grid)


def main() -> None:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolution", type=int_at_least(8, MAX_RESOLUTION), default=41,
                   help=f"nodes per axis of the HJ grids, 8..{MAX_RESOLUTION} (default 41)")
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args()
    info = machine()
    truths, rows = {}, []
    for name, system in pieces().items():
        start = time.perf_counter()
        gt = hj_ground_truth(system, resolution=(args.resolution,) * 3, progress=False)
        truths[name] = gt
        rows.append({"piece": name, "nodes_in_kernel": int((gt.values >= 0).sum()), "converged": gt.info.get("converged"),
                     "seconds": round(time.perf_counter() - start, 1)})
    ceiling = wall_ceiling(truths["full"], pieces()["full"])
    kernels = {name: gt.values >= 0 for name, gt in truths.items()}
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
        "the grid's dissipation differs between the three solves).", "",
        "**What the straight-wall lemma leaves to a smooth barrier whose set has no cut** (module docstring; walls "
        "only, the corners and the disc left out, so an estimate, not a bound; a smooth barrier can cut its set and "
        "do better, see the module docstring and reports/lane_keeping/): about "
        f"**{100 * ceiling['smooth_ceiling_share']:.1f} %** "
        f"of K's {ceiling['kernel_nodes']} nodes (periodic slice counted once) for the best of the 16 choices of a "
        f"circulation sense per wall, {ceiling['senses']} (bottom, right, top, left; +1 counter-clockwise); "
        f"{100 * ceiling['counter_clockwise_share']:.1f} % with every wall counter-clockwise, "
        f"{100 * ceiling['clockwise_share']:.1f} % with every wall clockwise.", ""])
    rows.append({"union_share_of_kernel": share, "union_nodes_outside_kernel": outside, **ceiling})
    write_results(args.out, "dubins_pieces", info, rows, text)


if __name__ == "__main__":
    raise SystemExit(run_guarded("dubins_pieces", lambda: main() or 0))
