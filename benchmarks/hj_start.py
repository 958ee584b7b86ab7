"""The Dubins car from an HJ start: fit h - MLP^2 to the kernel's value function, then check and train on.

Every learner start so far begins at C = S (docs/training.md, "3-D and periodic systems").  The HJ solver
already holds the kernel, so this measures a start taken from it instead, on the whole car and on its
left-turn piece (benchmarks.dubins_pieces):

1. V is solved with l = h (``target="h"``, so V <= h up to the grid) on a 41^3 grid, optionally for U scaled
   by ``--u-scale`` (a smaller kernel, with slack at its edge under the full U) or against a disturbance
   ``--disturbance D`` on every state (the robust kernel, with slack D |grad V|_1 on its boundary);
2. a fresh network (the learner's 32x32 tanh) is fitted by Adam so that h - MLP^2 follows V - eps:
   ``sqrt``: |MLP| regressed on sqrt(max(h - V, 0) + eps); ``direct``: h - MLP^2 and its gradient regressed
   on V - eps and grad V (gradient weight ``--gradient-weight``);
3. the condition is checked on uniform samples of X (c with the piece's own U; coverage and leak against
   the piece's own 41^3 kernel), and the grid's V itself is checked the same way (interpolated, its grid
   gradient, no network);
4. with ``--train-on``, the learner's Trainer goes on from the fitted network with each given set of
   TrainConfig overrides (JSON), and the result is checked again.

    .venv/bin/python -m benchmarks.hj_start
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from dataclasses import replace

import numpy as np
import torch

from benchmarks.dubins_pieces import pieces
from benchmarks.machine import machine, machine_line, write_results
from learner.train import TrainConfig, Trainer, make_barrier
from pcbf_verify.app.common import ArgumentParser, float_in, int_at_least, run_guarded
from pcbf_verify.app.train_cmd import SEED_MAX
from pcbf_verify.groundtruth.hj import hj_ground_truth
from pcbf_verify.systems.base import InputPolytope

GRID = (41, 41, 41)
CONTINUATIONS = (
    {"init_iterations": 0, "iterations": 600},
    {"init_iterations": 0, "iterations": 400, "final_iterations": 400, "lr": 0.001},
    {"init_iterations": 0, "iterations": 600, "final_iterations": 100, "exit_weight": 0.0, "lr": 0.001},
)


def scaled_inputs(system, factor: float):
    """The system with U scaled by ``factor`` about 0 (the HJ solve of a smaller input set)."""
    if factor == 1.0:
        return system
    V = system.inputs.vertices
    return replace(system, name=f"{system.name}_u{factor:g}",
                   inputs=InputPolytope.box(V.min(axis=0) * factor, V.max(axis=0) * factor))


def check(system, kernel: np.ndarray, ev: dict) -> dict:
    """Coverage and leak (shares of the kernel's samples), the violating share of C, min c and where violators sit."""
    inside = ev["h_theta"] >= 0
    bad = inside & (ev["c"] < 0)
    row = {"coverage": float((inside & kernel).sum() / kernel.sum()), "leak": float((inside & ~kernel).sum() / kernel.sum()),
           "violating": float(bad.sum() / max(inside.sum(), 1)), "min_c": float(ev["c"][inside].min()) if inside.any() else None}
    if bad.any():
        row["violator_h_theta_10_50_90"] = [round(float(q), 4) for q in np.quantile(ev["h_theta"][bad], [0.1, 0.5, 0.9])]
        row["violator_c_10_50_90"] = [round(float(q), 4) for q in np.quantile(ev["c"][bad], [0.1, 0.5, 0.9])]
    return row


def grid_condition(system, gt, x: np.ndarray) -> dict:
    """The condition of the grid's own V (interpolated, its grid gradient) at x: as NeuralBarrier.evaluate returns it."""
    V, grad = gt.value_and_gradient(x)
    ev = system.evaluate(x)
    lf = (grad * ev["f"]).sum(axis=1)
    lg = np.einsum("ni,nim->nm", grad, ev["g"])
    return {"h_theta": V, "c": (lf[:, None] + lg @ system.inputs.vertices.T).max(axis=1) + V}


def fit(system, gt, form: str, eps: float, steps: int, gradient_weight: float, seed: int):
    """A fresh learner network fitted so that h - MLP^2 follows V - eps (``form``: "sqrt" or "direct")."""
    torch.manual_seed(seed)
    barrier = make_barrier(system, TrainConfig(seed=seed))
    rng = np.random.default_rng(seed)
    x = system.lo + (system.hi - system.lo) * rng.random((200_000, system.n))
    values = system.evaluate(x)
    V, grad_v = gt.value_and_gradient(x)
    xt = torch.as_tensor(x)
    h, grad_h = torch.as_tensor(values["h"]), torch.as_tensor(values["grad_h"])
    target_v, target_g = torch.as_tensor(V - eps), torch.as_tensor(grad_v)
    root = torch.sqrt(torch.clamp(h - torch.as_tensor(V), min=0.0) + eps)
    optimizer = torch.optim.Adam(barrier.mlp.parameters(), lr=3e-3)
    for _ in range(steps):
        idx = torch.randint(0, len(x), (4096,))
        if form == "sqrt":
            loss = ((barrier.network(xt[idx]).abs() - root[idx]) ** 2).mean()
        else:
            y, jac = barrier.network_and_jacobian(xt[idx])
            h_theta = h[idx] - y * y
            grad = grad_h[idx] - 2 * y[:, None] * jac
            loss = ((h_theta - target_v[idx]) ** 2).mean() + gradient_weight * ((grad - target_g[idx]) ** 2).sum(1).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return barrier


MAX_SAMPLES = 10_000_000  # checked at once (the network and the system at every sample): 33 times the default


def main() -> None:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pieces", nargs="+", default=["left", "full"], choices=["left", "right", "full"])
    p.add_argument("--forms", nargs="+", default=["sqrt", "direct"], choices=["sqrt", "direct"])
    p.add_argument("--u-scale", type=float_in(0.0, strict=True), nargs="+", default=[1.0])
    p.add_argument("--disturbance", type=float_in(0.0), default=0.0,
                   help="V of the robust kernel: |d_i| <= this on every state, against the controller (slack for the fit)")
    p.add_argument("--eps", type=float_in(0.0), default=0.01)
    p.add_argument("--steps", type=int_at_least(0), default=6000)
    p.add_argument("--gradient-weight", type=float_in(0.0), default=1.0)
    p.add_argument("--samples", type=int_at_least(1, MAX_SAMPLES), default=300_000)
    p.add_argument("--train-on", action="store_true", help="go on with the Trainer from each start fitted at U scale 1")
    p.add_argument("--seed", type=int_at_least(0, SEED_MAX), default=0)
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--name", default="hj_start", help="results file name (without .md/.json)")
    args = p.parse_args()
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore", message="HJ kernel")  # the 41^3 solves stop at their horizon (documented)
    info = machine()
    rows = []
    for name in args.pieces:
        system = pieces()[name]
        kernel_gt = hj_ground_truth(system, resolution=GRID, progress=False)
        x = system.lo + (system.hi - system.lo) * np.random.default_rng(args.seed + 1).random((args.samples, system.n))
        kernel = kernel_gt.value(x) >= 0
        for factor in args.u_scale:
            value_gt = hj_ground_truth(scaled_inputs(system, factor), resolution=GRID, progress=False, target="h",
                                       disturbance=args.disturbance or None)
            where = {"piece": name, "u_scale": factor, "disturbance": args.disturbance}
            if factor == 1.0:
                rows.append({**where, "start": "grid V", **check(system, kernel, grid_condition(system, value_gt, x))})
            for form in args.forms:
                t0 = time.perf_counter()
                barrier = fit(system, value_gt, form, args.eps, args.steps, args.gradient_weight, args.seed)
                seconds = time.perf_counter() - t0
                start = f"fit ({form}{', gradient weight %g' % args.gradient_weight if form == 'direct' else ''})"
                rows.append({**where, "start": start, "seconds": round(seconds, 1),
                             **check(system, kernel, barrier.evaluate(x))})
                print(json.dumps(rows[-1]), flush=True)
                if not args.train_on or factor != 1.0:  # the continuations start from the kernel of U itself
                    continue
                for overrides in CONTINUATIONS:
                    fitted = make_barrier(system, TrainConfig(seed=args.seed))
                    fitted.load_state_dict(barrier.state_dict())
                    trainer = Trainer(system, TrainConfig(seed=args.seed, **overrides), barrier=fitted)
                    trainer.say = None
                    t0 = time.perf_counter()
                    trained = trainer.run(None)
                    rows.append({**where, "start": f"{start}, then trained {json.dumps(overrides)}",
                                 "seconds": round(time.perf_counter() - t0, 1),
                                 "events": [e["kind"] for e in trainer.history.collapses],
                                 **check(system, kernel, trained.evaluate(x))})
                    print(json.dumps(rows[-1]), flush=True)

    def pct(v):
        return "—" if v is None else f"{100 * v:.1f} %"

    lines = [f"# The Dubins car from an HJ start ({machine_line(info)})", "",
             f"`python -m benchmarks.hj_start {' '.join(sys.argv[1:])}`: V solved with l = h on 41³ grids, the learner's "
             f"network fitted to V − {args.eps:g} ({args.steps} Adam steps), checked on {args.samples} uniform samples of X "
             "(coverage, leak: shares of the piece's own 41³ kernel; violating: share of C with c < 0 under the "
             "piece's U).", "",
             "| piece | start | U scale | disturbance | training events | coverage | leak | C violating | min c | violators' h_θ (10/50/90 %) | seconds |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        minc = "—" if r["min_c"] is None else f"{r['min_c']:.3f}"
        quant = " / ".join(f"{q:.3f}" for q in r.get("violator_h_theta_10_50_90", [])) or "—"
        events = ", ".join(r["events"]) if r.get("events") else "—"
        lines.append(f"| {r['piece']} | {r['start']} | {r['u_scale']:g} | {r.get('disturbance', 0):g} | {events} | {pct(r['coverage'])} | {pct(r['leak'])} | "
                     f"{100 * r['violating']:.2f} % | {minc} | {quant} | {r.get('seconds', '—')} |")
    lines += ["", "Training events are the Trainer's (docs/training.md): after a collapse it restarts from a fresh network, "
              "so such a row no longer starts from the fit. The reading is in docs/training.md "
              "(\"The HJ value function as a start\")."]
    write_results(args.out, args.name, info, rows, "\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(run_guarded("hj_start", lambda: main() or 0))
