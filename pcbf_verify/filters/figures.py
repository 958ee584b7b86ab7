"""Figures and the comparison table of closed-loop runs: sets and trajectories, u(t), h_theta(t)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from pcbf_verify.filters.simulate import SimulationResult


def set_area(value: Callable[[np.ndarray], np.ndarray], system, level: float = 0.0, points: int = 401) -> float:
    """Return the area (2-D) or volume of {value >= level} in X, from a grid (2-D) or 20000 samples."""
    box = float(np.prod(system.hi - system.lo))
    if system.n == 2:
        axes = [np.linspace(a, b, points) for a, b in zip(system.lo, system.hi)]
        grid = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    else:
        grid = system.sample_box(np.random.default_rng(0), 20000)
    inside = np.asarray(value(grid)) >= level
    return float(box * np.mean(inside))


def comparison_table(results: list[SimulationResult], set_sizes: dict[str, float] | None = None) -> list[dict]:
    """Return one row per filter (safe-set size, deviation from u_des, time per step, exits) for a report."""
    rows = []
    for r in results:
        row = r.row()
        row["safe_set_size"] = None if set_sizes is None else set_sizes.get(r.name)
        rows.append(row)
    return rows


def table_markdown(rows: list[dict]) -> str:
    """Return the comparison rows as a Markdown table."""
    if not rows:
        return ""
    keys = list(rows[0])

    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r.get(k)) for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def plot_closed_loop(
    results: list[SimulationResult], system, barrier=None, path: str | Path | None = None,
    max_trajectories: int = 10, axes_states: tuple[int, int] = (0, 1),
):
    """Return a figure with, per filter: trajectories over S, C and the kernel; u(t) and its limits; h_theta(t)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    i, j = axes_states
    fig, ax = plt.subplots(len(results), 3, figsize=(13, 3.6 * len(results)), squeeze=False)
    grid = None
    if system.n == 2:
        g0 = np.linspace(system.lo[i], system.hi[i], 241)
        g1 = np.linspace(system.lo[j], system.hi[j], 241)
        G0, G1 = np.meshgrid(g0, g1)
        grid = np.stack([G0.ravel(), G1.ravel()], axis=1)
        h_s = system.h_values(grid).reshape(G0.shape)
        h_c = barrier.h(grid).reshape(G0.shape) if barrier is not None else None
        kern = system.in_kernel(grid)
    for row, r in enumerate(results):
        a = ax[row, 0]
        if grid is not None:
            a.contour(G0, G1, h_s, levels=[0], colors="k", linewidths=1.2)
            if h_c is not None:
                a.contourf(G0, G1, h_c, levels=[0, np.inf], colors=["tab:green"], alpha=0.25)
                a.contour(G0, G1, h_c, levels=[0], colors="tab:green", linewidths=1.0)
            if kern is not None:
                a.contour(G0, G1, kern.reshape(G0.shape).astype(float), levels=[0.5], colors="tab:purple",
                          linestyles="--", linewidths=1.0)
        for k in range(min(max_trajectories, len(r.x))):
            a.plot(r.x[k, :, i], r.x[k, :, j], lw=0.8)
            a.plot(r.x[k, 0, i], r.x[k, 0, j], "k.", ms=3)
        a.set_xlabel(system.state_names[i])
        a.set_ylabel(system.state_names[j])
        a.set_title(f"{r.name}: S (black), C (green), kernel (purple)")
        a.set_xlim(system.lo[i], system.hi[i])
        a.set_ylim(system.lo[j], system.hi[j])
        b = ax[row, 1]
        for k in range(min(max_trajectories, len(r.u))):
            b.step(r.t[:-1], r.u[k, :, 0], where="post", lw=0.8)
        if system.inputs.is_box:
            for lim in (system.inputs.lo[0], system.inputs.hi[0]):
                b.axhline(lim, color="r", ls="--", lw=0.8)
        b.set_xlabel("t [s]")
        b.set_ylabel(f"{system.input_names[0]}(t)")
        b.set_title("input and its limits")
        c = ax[row, 2]
        # Every observed point, the ones inside the hold intervals too: a dip between samples shows.
        hf = r.h_theta_fine if r.h_theta_fine is not None else r.h_theta
        tf = np.linspace(r.t[0], r.t[-1], hf.shape[1])
        for k in range(min(max_trajectories, len(hf))):
            c.plot(tf, hf[k], lw=0.8)
        c.axhline(0, color="k", lw=0.8)
        tol = r.figures.get("tolerance_C")
        if tol:
            c.axhline(-tol, color="r", ls=":", lw=0.8)
        c.set_xlabel("t [s]")
        c.set_ylabel("h_theta(x(t))")
        c.set_title("certificate along the trajectory")
        lo = np.nanmin(hf) if np.isfinite(np.nanmin(hf)) else -1
        c.set_ylim(max(lo, -1.0) - 0.05, np.nanmax(hf) + 0.05)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
