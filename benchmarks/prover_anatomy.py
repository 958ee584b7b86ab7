"""Where a proof's boxes go, and how many better bounds could save: a study of the committed models' proofs.

For each model: the proof's leaves by depth (log2 of X's area over the box's), the smallest c on the
boundary of C (points projected onto h_theta = 0 by Newton steps), and the box counts of two
*unsound* what-if decisions layered over the prover's own (each only decides boxes the prover left):

- ``ideal second order``: the exact second-order Taylor polynomials of c_v and h_theta at the box centre
  (finite differences, no remainder) decide it, minimized on a 25^n lattice of the box: what a perfect
  second-order form (certify/second_order.py is a sound one) could reach.
- ``sampled``: 400 uniform samples per box decide it (the floor no sound bound can beat).

Neither is used by the prover; they bound what a tighter sound form could reach.

    .venv/bin/python -m benchmarks.prover_anatomy
"""

from __future__ import annotations

import numpy as np

import certify.prove as prove_module
from benchmarks.machine import machine, machine_line, write_results
from pcbf_verify.app.common import ArgumentParser, run_guarded
from pcbf_verify.checkpoint import load_model

MODELS = ("reports/double_integrator/model.pt", "reports/inverted_pendulum/model.pt")


def _taylor2(fun, X: np.ndarray, eps: np.ndarray):
    """Value, gradient and Hessian of fun at X (K, n) by central differences."""
    K, n = X.shape
    f0 = fun(X)
    g, H = np.zeros((K, n)), np.zeros((K, n, n))
    unit = np.eye(n) * eps
    for i in range(n):
        fp, fm = fun(X + unit[i]), fun(X - unit[i])
        g[:, i] = (fp - fm) / (2 * eps[i])
        H[:, i, i] = (fp - 2 * f0 + fm) / eps[i] ** 2
        for j in range(i + 1, n):
            e, d = unit[i] + unit[j], unit[i] - unit[j]  # f(++) - f(+-) - f(-+) + f(--)
            H[:, i, j] = H[:, j, i] = (fun(X + e) - fun(X + d) - fun(X - d) + fun(X - e)) / (4 * eps[i] * eps[j])
    return f0, g, H


def _second_order(barrier, lo, hi, level: float, grid: int = 25):
    """Decide boxes by the exact second-order Taylor polynomials of c_v and h_theta at the centre (no remainder),
    minimized on a grid^n lattice of the box: what a perfect second-order form could decide."""
    X, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    n = X.shape[1]
    eps = (barrier.system.hi - barrier.system.lo) * 1e-5
    vertex = np.argmax(barrier.evaluate(X)["c_v"], axis=1)
    rows = np.arange(len(X))
    c0, gc, Hc = _taylor2(lambda Z: barrier.evaluate(Z)["c_v"][rows, vertex], X, eps)
    h0, gh, Hh = _taylor2(lambda Z: barrier.evaluate(Z)["h_theta"], X, eps)
    axis = np.linspace(-1.0, 1.0, grid)
    T = np.stack(np.meshgrid(*[axis] * n, indexing="ij"), axis=-1).reshape(-1, n)
    D = T[None] * r[:, None, :]

    def model(f0, g, H):
        return f0[:, None] + np.einsum("kmi,ki->km", D, g) + 0.5 * np.einsum("kmi,kij,kmj->km", D, H, D)

    cq, hq = model(c0, gc, Hc), model(h0, gh, Hh)
    inside = hq >= level
    outside = ~inside.any(axis=1)
    return ~outside & (np.where(inside, cq, np.inf).min(axis=1) > 0), outside


def _sampled(barrier, lo, hi, level: float, rng):
    proved, outside = np.zeros(len(lo), bool), np.zeros(len(lo), bool)
    for i in range(len(lo)):
        ev = barrier.evaluate(lo[i] + (hi[i] - lo[i]) * rng.random((400, lo.shape[1])))
        inside = ev["h_theta"] >= level
        outside[i] = not inside.any()
        proved[i] = inside.any() and ev["c"][inside].min() > 0
    return proved, outside


def _proof_with(barrier, extra):
    """The proof with ``extra(lo, hi) -> (proved, outside)`` deciding what the prover's decision left."""
    original = prove_module.decide_condition

    def wrapped(*args, **kwargs):
        decide = original(*args, **kwargs)

        def both(lo, hi):
            dec = decide(lo, hi)
            left = np.flatnonzero(~(dec.proved | dec.outside))
            if len(left) and not dec.counterexamples:
                proved, outside = extra(lo[left], hi[left])
                dec.outside[left[outside]] = True
                dec.proved[left[proved & ~outside]] = True
                if dec.bound is not None:
                    dec.bound[left[proved & ~outside]] = 0.0
            return dec
        return both

    prove_module.decide_condition = wrapped
    try:
        return prove_module.prove(barrier)
    finally:
        prove_module.decide_condition = original


def _boundary_c(barrier, rng, samples: int = 200_000) -> np.ndarray:
    n = barrier.system.n
    X = barrier.system.lo + (barrier.system.hi - barrier.system.lo) * rng.random((samples, n))
    for _ in range(8):
        h, g = barrier.value_and_grad(X)
        X = X - (h / np.maximum((g * g).sum(axis=1), 1e-12))[:, None] * g
    h, _ = barrier.value_and_grad(X)
    return barrier.evaluate(X[np.abs(h) < 1e-10])["c"]


def study(path: str) -> dict:
    barrier = load_model(path).barrier
    rng = np.random.default_rng(0)
    base = prove_module.prove(barrier)
    first = prove_module.prove(barrier, second_order=False)
    leaves = np.concatenate([base.artifacts["proved"], base.artifacts["outside"]])
    width = (leaves[:, 1] - leaves[:, 0]) / (barrier.system.hi - barrier.system.lo)
    depth = np.round(-np.log2(width).sum(axis=1)).astype(int)
    c_edge = _boundary_c(barrier, rng)
    second = _proof_with(barrier, lambda lo, hi: _second_order(barrier, lo, hi, 0.0))
    sampled = _proof_with(barrier, lambda lo, hi: _sampled(barrier, lo, hi, 0.0, rng))
    return {
        "model": path,
        "status": base.status,
        "boxes": base.figures["boxes_evaluated"],
        "boxes_without_second_order": first.figures["boxes_evaluated"],
        "leaves_by_depth": {int(d): int(k) for d, k in zip(*np.unique(depth, return_counts=True))},
        "boundary_points": int(len(c_edge)),
        "boundary_c_min": float(c_edge.min()),
        "boundary_c_q001": float(np.quantile(c_edge, 0.001)),
        "boundary_c_q01": float(np.quantile(c_edge, 0.01)),
        "second_order_boxes": second.figures["boxes_evaluated"],
        "sampled_boxes": sampled.figures["boxes_evaluated"],
    }


def _markdown(info: dict, rows: list) -> str:
    lines = [f"# Where the proof's boxes go ({machine_line(info)})", "",
             "Written by `benchmarks/prover_anatomy.py` (see its docstring: the two what-if decisions are unsound "
             "and only bound what a tighter sound form could save).", "",
             "| model | boxes (all forms) | without the second-order form | min c on ∂C | 0.1 % / 1 % quantile of c "
             "on ∂C | ideal second order (no remainder) | sampled decisions |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['model']} | {r['boxes']} | {r['boxes_without_second_order']} | {r['boundary_c_min']:.2g} | "
                     f"{r['boundary_c_q001']:.2g} / "
                     f"{r['boundary_c_q01']:.2g} | {r['second_order_boxes']} | {r['sampled_boxes']} |")
    lines += ["", "Leaves by depth (log2 of X's area over the leaf's; the first grid is depth 10):", ""]
    for r in rows:
        lines.append(f"- {r['model']}: " + ", ".join(f"{d}: {k}" for d, k in r["leaves_by_depth"].items()))
    return "\n".join(lines) + "\n"


def main() -> None:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", default=list(MODELS))
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args()
    for path in args.models:
        load_model(path)  # a bad model file is one line before the first study, not after it
    info = machine()
    rows = [study(path) for path in args.models]
    write_results(args.out, "prover_anatomy", info, rows, _markdown(info, rows))


if __name__ == "__main__":
    raise SystemExit(run_guarded("prover_anatomy", lambda: main() or 0))
