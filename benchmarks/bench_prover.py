"""Proof time and boxes against the state dimension and the network width: intervals alone vs linear bounds.

The benchmark family is valid by construction in any dimension n: blocks of double
integrators (and one single integrator when n is odd), one input per block in [-1, 1],
u = K x stabilizing, P from A_cl^T P + P A_cl = -I and rho = 1 / max_i K_i P^-1 K_i^T so that
K x is in U on the ellipse {x^T P x <= rho}; h = rho - x^T P x and h_theta = h - N^2 with a
random network N scaled to |N| <= ~0.05.  Then grad h . (A + B K) x = |x|^2 and the network
term is small, so c > 0 on C with room (the checks below prove it, they do not assume it).

    .venv/bin/python -m benchmarks.bench_prover --dims 2 3 4 6 --widths 16 32 64 --seconds 120
    .venv/bin/python -m benchmarks.bench_prover --append --models --dims 6 --widths 32 --seconds 300
    .venv/bin/python -m benchmarks.bench_prover --append --dims 2 3 4 6 --widths 32 --workers 1 2 --seconds 120
    .venv/bin/python -m benchmarks.bench_prover --append --models --dims 3 4 --widths 16 --seconds 60 \
        --bounds linear+interval second+linear+interval

With ``--workers``, each case runs as Dask proof subtrees (``certify.distributed.prove_distributed``) on a local
cluster of each given size, instead of in-process; the cluster is started before the clock starts.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.linalg
import torch

from benchmarks.machine import machine
from certify.cluster import ClusterSpec, open_session
from certify.distributed import prove_distributed
from certify.prove import MAX_PROOF_DIM, prove
from pcbf_verify.app.cluster_args import MAX_LOCAL_WORKERS
from pcbf_verify.app.common import ArgumentParser, float_in, int_at_least, run_guarded
from pcbf_verify.barrier import NeuralBarrier
from pcbf_verify.checkpoint import MAX_WIDTH, load_model
from pcbf_verify.errors import InputError
from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope

DI_GAIN = (-1.0, -1.5)


def lyapunov_chain(n: int):
    """The n-state system, its P and rho (see the module docstring)."""
    blocks = [2] * (n // 2) + [1] * (n % 2)
    m = len(blocks)
    A, B, K = np.zeros((n, n)), np.zeros((n, m)), np.zeros((m, n))
    i = 0
    for j, size in enumerate(blocks):
        if size == 2:
            A[i, i + 1] = 1.0
            B[i + 1, j] = 1.0
            K[j, i], K[j, i + 1] = DI_GAIN
        else:
            B[i, j] = 1.0
            K[j, i] = -1.0
        i += size
    P = scipy.linalg.solve_continuous_lyapunov((A + B @ K).T, -np.eye(n))
    rho = 1.0 / max(float(k @ np.linalg.solve(P, k)) for k in K)
    extent = np.sqrt(rho * np.diag(np.linalg.inv(P)))  # the ellipse's half-widths
    x = ca.SX.sym("x", n)
    system = ControlAffineSystem(
        name=f"lyapunov_chain_{n}",
        x=x,
        f=ca.mtimes(ca.DM(A), x),
        g=ca.DM(B),
        h=rho - ca.mtimes([x.T, ca.DM(P), x]),
        state_lo=tuple(-1.25 * extent),
        state_hi=tuple(1.25 * extent),
        inputs=InputPolytope.box([-1.0] * m, [1.0] * m),
        state_names=tuple(f"x{k}" for k in range(n)),
        input_names=tuple(f"u{k}" for k in range(m)),
    )
    return system, P, rho


def chain_barrier(n: int, width: int, seed: int = 0, activation: str = "tanh") -> NeuralBarrier:
    """h - N^2 on the n-state chain with a random (width, width) network scaled to a small output."""
    system, _, _ = lyapunov_chain(n)
    torch.manual_seed(seed)
    barrier = NeuralBarrier(system, hidden=(width, width), activation=activation)
    with torch.no_grad():
        barrier.mlp.layers[-1].weight.mul_(0.05 / np.sqrt(width))
        barrier.mlp.layers[-1].bias.zero_()
    return barrier


# The bound forms compared: name -> (linear bounds, second-order form, its Hessians' mean-value forms); the gap
# split goes with the linear bounds.  The default of pcbf-certify is "second+linear+interval".
KINDS = {"interval": (False, False, False), "linear+interval": (True, False, False),
         "second+linear+interval": (True, True, False), "fourth+second+linear+interval": (True, True, True)}


def _forms(kind: str) -> dict:
    linear, second, fourth = KINDS[kind]
    return {"linear": linear, "second_order": second, "fourth_order": fourth, "split": "gap" if linear else "widest"}


def run_case(n: int, width: int, kind: str, seconds: float, session=None, workers: int | None = None) -> dict:
    barrier = chain_barrier(n, width)
    forms = _forms(kind)
    start = time.perf_counter()
    if session is None:
        res = prove(barrier, max_seconds=seconds, max_boxes=50_000_000, **forms)
    else:
        res = prove_distributed(barrier, session=session, max_seconds=seconds, max_boxes=50_000_000, **forms)
    wall = time.perf_counter() - start
    f = res.figures
    split = forms["split"]
    return {"n": n, "width": width, "workers": workers, "bounds": kind, "split": split,
            "status": res.status, "boxes": f.get("boxes_evaluated"), "seconds": round(wall, 2),
            "max_depth": f.get("max_depth"), "c_lower_bound": f.get("c_lower_bound"),
            "undecided_volume_fraction": (f["undecided_volume"] / f["state_volume"]) if "undecided_volume" in f else None}


MODELS = ("reports/double_integrator/model.pt", "reports/inverted_pendulum/model.pt")


def run_model(path: str, kind: str, seconds: float) -> dict:
    """The committed model's proof (as pcbf-certify runs it, with all forms), or with fewer bound forms."""
    barrier = load_model(path).barrier
    forms = _forms(kind)
    start = time.perf_counter()
    res = prove(barrier, max_seconds=seconds, **forms)
    f = res.figures
    return {"model": path, "n": barrier.system.n, "width": list(barrier.hidden), "bounds": kind,
            "split": forms["split"], "status": res.status, "boxes": f.get("boxes_evaluated"),
            "seconds": round(time.perf_counter() - start, 2), "max_depth": f.get("max_depth"),
            "c_lower_bound": f.get("c_lower_bound")}


def _markdown(info: dict, data: dict) -> str:
    lines = [f"# Prover scaling (last run: {info['cpu']}, {info['cores']} cores, Python {info['python']})", "",
             "Every number below comes from `benchmarks/bench_prover.py` runs on this machine (2 cores shared with other",
             "sessions: the load average at start is part of the machine line; timings are wall-clock under that load).", ""]
    if data.get("models"):
        where = data.get("models_machine") or info  # files before models_machine: the last run's machine
        lines += [f"## Committed models ({where['cpu']}, load {where['load_average_1min_at_start']} at start)", "",
                  "| model | bounds | split | status | boxes | seconds | max depth |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['model']} | {r['bounds']} | {r['split']} | {r['status']} | {r['boxes']} | {r['seconds']} | "
                  f"{r['max_depth']} |" for r in data["models"]]
        lines.append("")
    for run in data.get("runs", []):
        lines += [f"## Lyapunov-chain barriers, budget {run['budget_seconds']:g} s per proof "
                  f"({run['machine']['cpu']}, load {run['machine']['load_average_1min_at_start']} at start)", "",
                  "| n | width | workers | bounds | split | status | boxes | seconds | max depth | undecided share of X |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['n']} | {r['width']} | {r.get('workers') or 'in-process'} | {r['bounds']} | {r['split']} | "
                  f"{r['status']} | {r['boxes']} | "
                  f"{r['seconds']} | {r['max_depth']} | {r['undecided_volume_fraction']:.3g} |" for r in run["rows"]]
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dims", type=int_at_least(1, MAX_PROOF_DIM), nargs="*", default=[2, 3, 4, 6],
                   help=f"state dimensions, 1..{MAX_PROOF_DIM} (the prover's range; none: with --models, only those)")
    p.add_argument("--widths", type=int_at_least(1, MAX_WIDTH), nargs="+", default=[16, 32, 64])
    p.add_argument("--seconds", type=float_in(0.0, strict=True), default=300.0, help="proof budget per case")
    p.add_argument("--out", default="benchmarks/results/prover")
    p.add_argument("--models", action="store_true", help="also the committed DI and pendulum models")
    p.add_argument("--append", action="store_true", help="add to the results already in --out")
    p.add_argument("--workers", type=int_at_least(1, MAX_LOCAL_WORKERS), nargs="+", default=None,
                   help="run each case as Dask subtrees on local clusters of these sizes (default: in-process)")
    p.add_argument("--bounds", choices=("all", *KINDS), nargs="+", default=["all"])
    args = p.parse_args()
    info = machine()
    out = Path(args.out)
    try:
        data = json.loads(out.with_suffix(".json").read_text()) if args.append and out.with_suffix(".json").exists() else {}
    except (OSError, ValueError) as exc:
        raise InputError(f"--append: cannot read {out.with_suffix('.json')} ({exc})") from None
    if "rows" in data:  # a file from the first version of this script: one run at the top level
        data = {"runs": [{"machine": data["machine"], "budget_seconds": data["budget_seconds"], "rows": data["rows"]}]}
    data["machine"] = info
    rows = []
    kinds = list(KINDS) if "all" in args.bounds else args.bounds
    for workers in args.workers or [None]:
        with open_session(ClusterSpec(workers=workers) if workers else None) as session:
            for n in args.dims:
                for width in args.widths:
                    for kind in kinds:
                        row = run_case(n, width, kind, args.seconds, session, workers)
                        rows.append(row)
                        print(json.dumps(row), flush=True)
    if rows:
        data.setdefault("runs", []).append({"machine": info, "budget_seconds": args.seconds, "rows": rows})
    if args.models:
        data["models"], data["models_machine"] = [], info
        for path in MODELS:
            for kind in KINDS:
                data["models"].append(run_model(path, kind, max(args.seconds, 120.0)))
                print(json.dumps(data["models"][-1]), flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(data, indent=2) + "\n")
    out.with_suffix(".md").write_text(_markdown(info, data))


if __name__ == "__main__":
    raise SystemExit(run_guarded("bench_prover", lambda: main() or 0))
