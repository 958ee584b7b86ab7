"""Where the network's sign splits the set a barrier must carve (issue 12; docs/training.md, "The sign of MLP").

``h_theta = h - MLP^2`` does not change when MLP changes sign, so where two regions that ``C`` must leave (``delta >
h``) meet, MLP needs one sign on both, or it crosses zero between them and ``h_theta = h`` along the crossing keeps
states in ``C`` that should not be.  For each row: training alone (seed 0), then on 300 000 uniform samples of ``X``
the share of ``C``'s samples that violate the condition, coverage and leak of the kernel (the point mass's closed
form, the walled arena's 41^3 HJ kernel), and per region of ``S`` outside the kernel (the point mass: near each
position face, moving toward it; the walled arena: nearest each wall, split by the heading's component along it)
the share of samples with MLP > 0 and the violating samples of ``C`` there.

    PYTHONPATH=. .venv/bin/python -m benchmarks.network_sign [--only NAME ...]
"""

from __future__ import annotations

import time

import numpy as np
import torch

from benchmarks.machine import machine_line, run_named_rows
from learner.config import TrainConfig
from learner.train import train
from pcbf_verify.app.common import run_guarded
from pcbf_verify.groundtruth.hj import hj_ground_truth
from pcbf_verify.systems import get_system

POINT_MASS = "examples.user_systems:point_mass"
ARENA = "examples.user_systems:walled_arena"
ROWS = [  # (name, system, TrainConfig keywords)
    ("point_mass", POINT_MASS, {}),
    ("point_mass, output bias 0.05", POINT_MASS, {"output_bias": 0.05}),
    ("point_mass, output bias 0.2", POINT_MASS, {"output_bias": 0.2}),
    # the settings of the restart that the output bias 0.2 row keeps (a dip's second candidate), without the bias
    ("point_mass, lr 0.003, input homotopy 2", POINT_MASS, {"lr": 0.003, "input_homotopy": 2.0}),
    ("walled_arena", ARENA, {}),
    ("walled_arena, output bias 0.5", ARENA, {"output_bias": 0.5}),
]
SAMPLES = 300_000


def regions(system, x: np.ndarray) -> dict[str, np.ndarray]:
    """Masks of the parts of S outside the kernel that C must leave, by the face or wall they lie at."""
    if system.name == "point_mass":
        b = system.params["bound"]
        return {"px+ (px > b/2, vx > 0.3 b)": (x[:, 0] > b / 2) & (x[:, 2] > 0.3 * b),
                "px- (px < -b/2, vx < -0.3 b)": (x[:, 0] < -b / 2) & (x[:, 2] < -0.3 * b),
                "py+ (py > b/2, vy > 0.3 b)": (x[:, 1] > b / 2) & (x[:, 3] > 0.3 * b),
                "py- (py < -b/2, vy < -0.3 b)": (x[:, 1] < -b / 2) & (x[:, 3] < -0.3 * b)}
    a = system.params["arena"]
    d = np.stack([x[:, 0], a - x[:, 0], x[:, 1], a - x[:, 1]], axis=1)
    nearest = d.argmin(axis=1)
    out = {}
    for i, wall in enumerate(("west", "east", "south", "north")):
        along = np.sin(x[:, 2]) if i < 2 else np.cos(x[:, 2])
        out[f"{wall}, heading along it > 0"] = (nearest == i) & (along > 0)
        out[f"{wall}, heading along it <= 0"] = (nearest == i) & (along <= 0)
    return out


def run_row(name: str, ref: str, options: dict) -> dict:
    system = get_system(ref)
    start = time.perf_counter()
    barrier, history = train(system, TrainConfig(seed=0, **options))
    seconds = time.perf_counter() - start
    x = system.lo + (system.hi - system.lo) * np.random.default_rng(0).random((SAMPLES, system.n))
    ev = barrier.evaluate(x)
    with torch.no_grad():
        mlp = barrier.network(torch.as_tensor(x)).numpy()
    if system.kernel is not None:
        kernel, source = system.kernel(x), "closed form"
    else:
        kernel, source = hj_ground_truth(system, resolution=(41,) * system.n, progress=False).contains(x), "HJ 41³"
    in_c = ev["h_theta"] >= 0
    bad = in_c & (ev["c"] < 0)
    carve = system.true_safe(x) & ~kernel
    k = max(int(kernel.sum()), 1)
    parts = []
    for region, mask in regions(system, x).items():
        sel = mask & carve
        parts.append({"region": region, "samples": int(sel.sum()),
                      "positive": float((mlp[sel] > 0).mean()) if sel.any() else None,
                      "median_mlp": float(np.median(mlp[sel])) if sel.any() else None,
                      "violating": int((bad & mask).sum())})
    return {"row": name, "system": ref, "options": options, "kernel": source,
            "coverage": float((in_c & kernel).sum() / k), "leak": float((in_c & ~kernel).sum() / k),
            "violating": float(bad.sum() / max(int(in_c.sum()), 1)), "violating_samples": int(bad.sum()),
            "restarts": len(history.restarts), "train_seconds": round(seconds, 1), "regions": parts}


def text_of(rows: list, info: dict) -> str:
    lines = [f"# The sign of MLP where C must be carved ({machine_line(info)})", "",
             "Training alone, seed 0 (`benchmarks/network_sign.py`; its docstring says what each column is).", "",
             "| row | kernel | coverage | leak | violating share of `C` | restarts | training |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['row']} | {r['kernel']} | {100 * r['coverage']:.1f} % | {100 * r['leak']:.1f} % | "
                     f"{100 * r['violating']:.3f} % | {r['restarts']} | {r['train_seconds']} s |")
    for r in rows:
        lines += ["", f"**{r['row']}**: per region of `S` outside the kernel", "",
                  "| region | samples | MLP > 0 | median MLP | violating samples of `C` there |", "|---|---|---|---|---|"]
        for p in r["regions"]:
            pos = "—" if p["positive"] is None else f"{100 * p['positive']:.1f} %"
            med = "—" if p["median_mlp"] is None else f"{p['median_mlp']:+.3f}"
            lines.append(f"| {p['region']} | {p['samples']} | {pos} | {med} | {p['violating']} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    run_named_rows(__doc__, "network_sign", ROWS, run_row, text_of,
                   lambda r: f"coverage {r['coverage']:.3f}, violating {r['violating']:.4f}, {r['train_seconds']} s")


if __name__ == "__main__":
    raise SystemExit(run_guarded("network_sign", lambda: main() or 0))
