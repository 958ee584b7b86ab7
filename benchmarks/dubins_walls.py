"""Which part of the Dubins car the 3-D learner fails on: its walls, their corners, or the disc (issue 12).

Training alone (no learn-verify loop), seed 0, on the Dubins car and on systems that keep one part of it:

- ``examples.user_systems:walled_arena``: the car's square arena without the disc (four walls and their corners);
- ``examples.user_systems:round_arena``: one round wall, no corners; symmetric under rotations, so its kernel is a
  function of two variables (the distance to the centre, the heading's angle from the radius), written in
  Cartesian states;
- ``examples.user_systems:ring_road`` and ``lane_keeping``: one straight wall pair, whose kernels are in closed
  form; the defaults certify both (docs/training.md, "A smooth barrier can cut C").

For the walled arena, the training settings a reader would try next: a wider or deeper network, more samples, a
steeper start, more iterations, a longer feasibility-first finish, a faster rate of alpha, SiLU, the softplus
output, the violation search.  Each row: the share of the kernel C covers, C's leak outside it (both as a share of
vol K), the share of C's samples where c < 0, the smallest c there, on 300 000 uniform samples of X; the kernel is
the closed form where the system has one, else the 41^3 HJ kernel (which erodes the true one by about 3 % on the
Dubins car, docs/training.md, so a leak of that size is within its resolution).  For the walled arena's default
row it also splits c at the violating samples near one wall (closer than 1 to it, farther than 1 from the others)
into the drift along the wall, the drift toward it, the turning authority |dh_theta/dtheta| u_max and alpha(h_theta).

    PYTHONPATH=. .venv/bin/python -m benchmarks.dubins_walls [--only NAME ...]
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks.machine import machine_line, run_named_rows
from learner.config import TrainConfig
from learner.train import train
from pcbf_verify.app.common import run_guarded
from pcbf_verify.groundtruth.hj import hj_ground_truth
from pcbf_verify.systems import get_system

ARENA = "examples.user_systems:walled_arena"
ROWS = [  # (name, system, TrainConfig keywords)
    ("dubins_car", "dubins_car", {}),
    ("walled_arena", ARENA, {}),
    ("walled_arena, hidden 64,64", ARENA, {"hidden": (64, 64)}),
    ("walled_arena, hidden 32,32,32", ARENA, {"hidden": (32, 32, 32)}),
    ("walled_arena, 8192 samples", ARENA, {"samples": 8192}),
    ("walled_arena, 16384 samples", ARENA, {"samples": 16384}),
    ("walled_arena, init_scale 6", ARENA, {"init_scale": 6.0}),
    ("walled_arena, 4000 iterations", ARENA, {"iterations": 4000}),
    ("walled_arena, 1000 final iterations", ARENA, {"final_iterations": 1000}),
    ("walled_arena, gamma 3", ARENA, {"gamma": 3.0}),
    ("walled_arena, SiLU", ARENA, {"activation": "silu"}),
    ("walled_arena, softplus output", ARENA, {"output": "softplus"}),
    ("walled_arena, 512 attack points", ARENA, {"attack_points": 512}),
    ("round_arena", "examples.user_systems:round_arena", {}),
    ("ring_road", "examples.user_systems:ring_road", {}),
    ("lane_keeping", "examples.user_systems:lane_keeping", {}),
]
SAMPLES = 300_000


def in_kernel(system, x: np.ndarray) -> tuple[np.ndarray, str]:
    if system.kernel is not None:
        return system.kernel(x), "closed form"
    gt = hj_ground_truth(system, resolution=(41,) * system.n, progress=False)
    return gt.contains(x), "HJ 41³"


def wall_terms(barrier, x: np.ndarray, ev: dict) -> dict:
    """Quantiles of the terms of c at the walled arena's violating samples near exactly one wall."""
    system = barrier.system
    arena = system.params["arena"]
    _, grad = barrier.value_and_grad(x)
    in_c, bad = ev["h_theta"] >= 0, (ev["h_theta"] >= 0) & (ev["c"] < 0)
    d = np.stack([x[:, 0], arena - x[:, 0], x[:, 1], arena - x[:, 1]], axis=1)
    ds = np.sort(d, axis=1)
    one_wall = (ds[:, 0] < 1.0) & (ds[:, 1] > 1.0)
    speed, u_max = system.params["speed"], system.params["u_max"]
    tx, ty = grad[:, 0] * speed * np.cos(x[:, 2]), grad[:, 1] * speed * np.sin(x[:, 2])
    ew = d.argmin(axis=1) < 2  # nearest wall west or east
    terms = {"along the wall": np.where(ew, ty, tx), "toward or away from it": np.where(ew, tx, ty),
             "turning authority": np.abs(grad[:, 2]) * u_max, "alpha(h_theta)": barrier.alpha(ev["h_theta"])}
    band = in_c & (ev["h_theta"] < 0.02) & (ev["c"] >= 0) & one_wall
    out = {"violating_near_one_wall": int((bad & one_wall).sum()), "violating": int(bad.sum())}
    for name, t in terms.items():
        out[name] = {"violating": np.quantile(t[bad & one_wall], [0.1, 0.5, 0.9]).round(3).tolist(),
                     "satisfied_boundary_band": np.quantile(t[band], [0.1, 0.5, 0.9]).round(3).tolist()}
    return out


def run_row(name: str, ref: str, options: dict, rng_seed: int = 0) -> dict:
    system = get_system(ref)
    start = time.perf_counter()
    barrier, history = train(system, TrainConfig(seed=0, **options))
    seconds = time.perf_counter() - start
    rng = np.random.default_rng(rng_seed)
    x = system.lo + (system.hi - system.lo) * rng.random((SAMPLES, system.n))
    ev = barrier.evaluate(x)
    in_c = ev["h_theta"] >= 0
    kernel, source = in_kernel(system, x)
    k = max(int(kernel.sum()), 1)
    row = {"row": name, "system": ref, "options": {key: list(v) if isinstance(v, tuple) else v
                                                  for key, v in options.items()},
           "kernel": source, "coverage": float((in_c & kernel).sum() / k), "leak": float((in_c & ~kernel).sum() / k),
           "violating": float((in_c & (ev["c"] < 0)).sum() / max(int(in_c.sum()), 1)),
           "min_c": float(ev["c"][in_c].min()) if in_c.any() else None,
           "restarts": len(history.restarts),
           "train_seconds": round(seconds, 1)}
    if name == "walled_arena":
        row["terms"] = wall_terms(barrier, x, ev)
    return row


def text_of(rows: list, info: dict) -> str:
    def pct(v):
        return "—" if v is None else f"{100 * v:.1f} %"

    lines = [f"# Which part of the Dubins car the 3-D learner fails on ({machine_line(info)})", "",
             "Training alone, seed 0 (`benchmarks/dubins_walls.py`; its docstring says what each column is). "
             "The kernel is the closed form where the system has one, else the 41³ HJ kernel.", "",
             "| row | kernel | coverage | leak | violating share of `C` | min `c` on `C` | restarts | training |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['row']} | {r['kernel']} | {pct(r['coverage'])} | {pct(r['leak'])} | "
                     f"{100 * r['violating']:.3f} % | {'—' if r['min_c'] is None else format(r['min_c'], '.3f')} | "
                     f"{r['restarts']} | {r['train_seconds']} s |")
    terms = next((r["terms"] for r in rows if "terms" in r), None)
    if terms:
        lines += ["", f"The walled arena's default row: {terms['violating_near_one_wall']} of its "
                  f"{terms['violating']} violating samples lie near one wall only (closer than 1 to it, farther than 1 "
                  "from the others). The terms of `c` there (10th, 50th, 90th percentile), against the satisfied "
                  "samples of `C`'s boundary band (`h_θ` < 0.02) near one wall:", "",
                  "| term of `c` | at the violations | on the satisfied boundary band |", "|---|---|---|"]
        for name, q in terms.items():
            if isinstance(q, dict):
                lines.append(f"| {name} | {q['violating']} | {q['satisfied_boundary_band']} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    run_named_rows(__doc__, "dubins_walls", ROWS, run_row, text_of,
                   lambda r: (f"coverage {r['coverage']:.3f}, leak {r['leak']:.3f}, "
                              f"violating {r['violating']:.4f}, {r['train_seconds']} s"))


if __name__ == "__main__":
    raise SystemExit(run_guarded("dubins_walls", lambda: main() or 0))
