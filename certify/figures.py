"""Report figures (PNG for Markdown, PDF for LaTeX): sets, margin heat map, proof boxes, training history, loop rounds.

Each figure is drawn with the object-oriented matplotlib API (no pyplot state), so
reports can be written from any thread and never open a window.  Systems with more
than two states are drawn as a 2-D slice through the first two states, the others
held at the centre of X; captions in the appendix say so.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import numpy as np
from matplotlib.colors import ListedColormap, TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from certify.loop_record import growth_rows, loop_held_index, loop_record

FIGURE_ORDER = ("sets", "margin", "proof", "robust_proof", "closed_loop", "training", "loop")
SET_RESOLUTION = 401  # points per axis for the set and margin figures drawn from a barrier
MAX_PIXELS = 800  # images are downsampled to this many pixels per axis to keep PDFs small
PROOF_COLOURS = {"proved": "#4daf4a", "outside": "#d9d9d9", "undecided": "#e41a1c"}


def slice_centre(cert: dict) -> np.ndarray:
    """Return the point (centre of X) at which states beyond the first two are held."""
    dom = cert["claim"]["domain"]
    return (np.asarray(dom["state_lo"], dtype=float) + np.asarray(dom["state_hi"], dtype=float)) / 2


def _plane(cert: dict, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return axes a0, a1 over the first two states of X and the points (r*r, n) of the slice."""
    dom = cert["claim"]["domain"]
    lo, hi = np.asarray(dom["state_lo"], dtype=float), np.asarray(dom["state_hi"], dtype=float)
    a0 = np.linspace(lo[0], hi[0], resolution)
    a1 = np.linspace(lo[1], hi[1], resolution)
    g0, g1 = np.meshgrid(a0, a1, indexing="ij")
    pts = np.tile(slice_centre(cert), (g0.size, 1))
    pts[:, 0], pts[:, 1] = g0.ravel(), g1.ravel()
    return a0, a1, pts


def _labels(ax, cert: dict) -> None:
    names = cert["system"]["state_names"]
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])


def _slice_title(cert: dict, title: str) -> str:
    names = cert["system"]["state_names"]
    if len(names) <= 2:
        return title
    return f"{title}\n(slice: {', '.join(names[2:])} at the centre of X)"


def _counterexample_points(cert: dict) -> np.ndarray:
    pts = [c["x"] for c in cert.get("counterexamples", []) if len(c.get("x", [])) >= 2]
    return np.asarray(pts, dtype=float).reshape(-1, len(cert["system"]["state_names"])) if pts else np.zeros((0, 2))


def _mark_counterexamples(ax, cert: dict) -> list:
    pts = _counterexample_points(cert)
    if not len(pts):
        return []
    ax.plot(pts[:, 0], pts[:, 1], "x", color="#e41a1c", markersize=8, markeredgewidth=2, zorder=5)
    label = "counterexample" if len(cert["system"]["state_names"]) <= 2 else "counterexample (projected)"
    return [Line2D([], [], linestyle="none", marker="x", color="#e41a1c", markeredgewidth=2, label=label)]


def _save(fig: Figure, folder: Path, stem: str) -> str:
    """Write the figure as PNG and PDF, cropped to one tight box (legends outside the axes included); return the stem.

    The box is computed once for both files: ``bbox_inches="tight"`` would draw the figure
    an extra time per file, and drawing is most of a report's figure time.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    box = fig.get_tightbbox(canvas.get_renderer()).padded(0.1)  # 0.1 in: savefig's own pad_inches default
    fig.savefig(folder / f"{stem}.png", dpi=150, bbox_inches=box)
    fig.savefig(folder / f"{stem}.pdf", bbox_inches=box)
    return stem


def _indicator_contour(ax, a0, a1, mask: np.ndarray, colour: str, style: str = "solid", width: float = 1.8) -> bool:
    """Draw the edge of a boolean region; return whether there was an edge to draw."""
    values = mask.astype(float)
    if values.min() == values.max():
        return False
    ax.contour(a0, a1, values.T, levels=[0.5], colors=[colour], linestyles=[style], linewidths=[width])
    return True


def sets_figure(cert: dict, barrier, folder: Path, kernel=None) -> str | None:
    """Draw S, {h >= 0}, C = {h_theta >= 0} and the viability kernel (where known); return the stem or None.

    ``kernel`` is the indicator the grid check measured coverage with (None: the system's closed
    form, False: no kernel); the certificate's ``coverage.ground_truth.source`` labels it.
    """
    if barrier is None:
        return None
    if len(cert["system"]["state_names"]) == 1:
        return _sets_figure_1d(cert, barrier, folder)
    system = barrier.system
    a0, a1, pts = _plane(cert, SET_RESOLUTION)
    shape = (len(a0), len(a1))
    in_s = np.asarray(system.in_true_safe_set(pts), dtype=bool).reshape(shape)
    in_h = (system.h_values(pts) >= 0).reshape(shape)
    in_c = (np.asarray(barrier.h(pts)) >= 0).reshape(shape)
    if kernel is None:
        kernel = system.in_kernel if system.kernel is not None else None
    kernel = kernel(pts) if callable(kernel) else None
    source = ((cert.get("coverage") or {}).get("ground_truth") or {}).get("source")

    fig = Figure(figsize=(6.0, 4.8))
    ax = fig.add_subplot()
    extent = (a0[0], a0[-1], a1[0], a1[-1])
    ax.imshow(np.where(in_c, 1.0, np.nan).T, origin="lower", extent=extent, aspect="auto",
              cmap=ListedColormap(["#9ecae1"]), vmin=0, vmax=1, interpolation="nearest")
    handles: list = [Patch(facecolor="#9ecae1", label=r"$C = \{h_\theta \geq 0\}$")]
    _indicator_contour(ax, a0, a1, in_s, "black", "solid")
    handles.append(Line2D([], [], color="black", label="S (true safe set)"))
    _indicator_contour(ax, a0, a1, in_h, "#ff7f00", "dashed")
    handles.append(Line2D([], [], color="#ff7f00", linestyle="dashed", label=r"$\{h \geq 0\}$"))
    if kernel is not None:
        _indicator_contour(ax, a0, a1, np.asarray(kernel, dtype=bool).reshape(shape), "#984ea3", "dotted", 2.2)
        label = "viability kernel (HJ)" if source == "hj" else "viability kernel"
        handles.append(Line2D([], [], color="#984ea3", linestyle="dotted", linewidth=2.2, label=label))
    handles += _mark_counterexamples(ax, cert)
    ax.set_xlim(a0[0], a0[-1])
    ax.set_ylim(a1[0], a1[-1])
    _labels(ax, cert)
    ax.set_title(_slice_title(cert, "Safe sets"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    return _save(fig, folder, "sets")


def _sets_figure_1d(cert: dict, barrier, folder: Path) -> str:
    """One state: h, h_theta and c along X, with C and S shaded; return the stem."""
    dom = cert["claim"]["domain"]
    xs = np.linspace(dom["state_lo"][0], dom["state_hi"][0], 2001)[:, None]
    ev = barrier.evaluate(xs)
    in_s = np.asarray(barrier.system.in_true_safe_set(xs), dtype=bool)
    in_c = np.asarray(ev["h_theta"]) >= 0
    fig = Figure(figsize=(6.0, 3.6))
    ax = fig.add_subplot()
    x = xs[:, 0]
    ax.fill_between(x, 0, 1, where=in_s, transform=ax.get_xaxis_transform(), color="#eeeeee", label="S (true safe set)")
    ax.fill_between(x, 0, 1, where=in_c, transform=ax.get_xaxis_transform(), color="#9ecae1", alpha=0.6,
                    label=r"$C = \{h_\theta \geq 0\}$")
    ax.plot(x, ev["h"], color="#ff7f00", linestyle="dashed", label="h")
    ax.plot(x, ev["h_theta"], color="#377eb8", label=r"$h_\theta$")
    ax.plot(x, np.where(in_c, ev["c"], np.nan), color="#4daf4a", label="c on C")
    ax.axhline(float(cert["claim"]["margin"]), color="black", linewidth=0.8)
    pts = [c["x"][0] for c in cert.get("counterexamples", [])]
    if pts:
        ax.plot(pts, [c["c"] for c in cert["counterexamples"]], "x", color="#e41a1c", markeredgewidth=2,
                label="counterexample")
    ax.set_xlabel(cert["system"]["state_names"][0])
    ax.set_title("Safe sets and margin (one state)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    return _save(fig, folder, "sets")


def _grid_from_artifacts(art: dict, cert: dict):
    """Return (a0, a1, h_theta, c) with arrays indexed [i0, i1], or None if the artifacts do not hold a 2-D grid."""
    axes = art.get("axes")
    h_theta, c = art.get("h_theta"), art.get("c")
    if axes is None or h_theta is None or c is None or len(axes) < 2:
        return None
    a0, a1 = np.asarray(axes[0], dtype=float).ravel(), np.asarray(axes[1], dtype=float).ravel()
    h_theta, c = np.asarray(h_theta, dtype=float), np.asarray(c, dtype=float)
    if h_theta.size != a0.size * a1.size or c.size != h_theta.size:
        return None
    indexing = art.get("indexing", "ij")
    if h_theta.ndim == 2 and h_theta.shape == (a1.size, a0.size) and (a0.size != a1.size or indexing == "xy"):
        h_theta, c = h_theta.T, c.T
    return a0, a1, h_theta.reshape(a0.size, a1.size), c.reshape(a0.size, a1.size)


def _downsample(a0, a1, *arrays):
    s0 = max(1, math.ceil(len(a0) / MAX_PIXELS))
    s1 = max(1, math.ceil(len(a1) / MAX_PIXELS))
    return (a0[::s0], a1[::s1], *[arr[::s0, ::s1] for arr in arrays])


def margin_figure(cert: dict, grid_artifacts: dict | None, barrier, folder: Path) -> str | None:
    """Draw c(x) as a heat map over C with the level c = m and counterexamples; return the stem or None."""
    grid = _grid_from_artifacts(grid_artifacts, cert) if grid_artifacts else None
    if grid is None and barrier is not None and len(cert["system"]["state_names"]) >= 2:
        a0, a1, pts = _plane(cert, SET_RESOLUTION)
        ev = barrier.evaluate(pts)
        grid = (a0, a1, np.asarray(ev["h_theta"]).reshape(len(a0), len(a1)), np.asarray(ev["c"]).reshape(len(a0), len(a1)))
    if grid is None:
        return None
    a0, a1, h_theta, c = _downsample(*grid)
    margin = float(cert["claim"]["margin"])
    inside = h_theta >= 0
    fig = Figure(figsize=(6.0, 4.8))
    ax = fig.add_subplot()
    extent = (a0[0], a0[-1], a1[0], a1[-1])
    handles: list = []
    if inside.any() and np.isfinite(c[inside]).any():
        shown = np.where(inside & np.isfinite(c), c, np.nan)
        vmin, vmax = float(np.nanmin(shown)), float(np.nanmax(shown))
        if vmin < margin < vmax:
            norm = TwoSlopeNorm(vcenter=margin, vmin=vmin, vmax=vmax)
        else:
            norm = None
        image = ax.imshow(shown.T, origin="lower", extent=extent, aspect="auto", cmap="RdBu", norm=norm,
                          vmin=None if norm else vmin, vmax=None if norm else vmax, interpolation="nearest")
        fig.colorbar(image, ax=ax, label="c(x)")
        below = inside & (c < margin)
        if below.any():
            ax.contour(a0, a1, np.where(inside, c, np.nanmax(shown)).T, levels=[margin], colors=["black"], linewidths=[1.2])
            handles.append(Line2D([], [], color="black", label=f"c = m = {margin:g}"))
        _indicator_contour(ax, a0, a1, inside, "#555555", "dashed", 1.0)
        handles.append(Line2D([], [], color="#555555", linestyle="dashed", label=r"edge of C"))
    else:
        ax.text(0.5, 0.5, "C is empty in this plane", ha="center", va="center", transform=ax.transAxes)
    handles += _mark_counterexamples(ax, cert)
    ax.set_xlim(a0[0], a0[-1])
    ax.set_ylim(a1[0], a1[-1])
    _labels(ax, cert)
    ax.set_title(_slice_title(cert, "Margin c(x) on C"))
    if handles:
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8, frameon=False)
    return _save(fig, folder, "margin")


def box_arrays(value: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """Return (lo, hi) arrays (K, n) from the ways a check may hand over boxes, or None."""
    if value is None:
        return None
    if isinstance(value, dict):
        lo, hi = value.get("lo"), value.get("hi")
    elif isinstance(value, (tuple, list)) and len(value) == 2 and not np.isscalar(value[0]):
        lo, hi = value
    else:
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 3 or arr.shape[1] != 2:
            return None
        lo, hi = arr[:, 0, :], arr[:, 1, :]
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if lo.ndim == 1:  # a single box
        lo, hi = lo[None, :], hi[None, :]
    if lo.shape != hi.shape or lo.ndim != 2:
        return None
    return lo, hi


def _coverage_raster(lo, hi, x_edges, y_edges) -> np.ndarray:
    """Return a boolean raster: pixels touched by any box (every box paints at least one pixel)."""
    nx, ny = len(x_edges) - 1, len(y_edges) - 1
    i0 = np.clip(np.searchsorted(x_edges, lo[:, 0], side="right") - 1, 0, nx - 1)
    i1 = np.clip(np.searchsorted(x_edges, hi[:, 0], side="left"), i0 + 1, nx)
    j0 = np.clip(np.searchsorted(y_edges, lo[:, 1], side="right") - 1, 0, ny - 1)
    j1 = np.clip(np.searchsorted(y_edges, hi[:, 1], side="left"), j0 + 1, ny)
    # 2-D difference array: four corner updates per box, then prefix sums, all vectorized.
    diff = np.zeros((nx + 1, ny + 1), dtype=np.int64)
    np.add.at(diff, (i0, j0), 1)
    np.add.at(diff, (i1, j0), -1)
    np.add.at(diff, (i0, j1), -1)
    np.add.at(diff, (i1, j1), 1)
    return np.cumsum(np.cumsum(diff, axis=0), axis=1)[:nx, :ny] > 0


def proof_figure(cert: dict, proof_artifacts: dict | None, folder: Path, stem: str = "proof",
                 title: str = "Interval branch-and-bound boxes") -> str | None:
    """Draw the branch-and-bound boxes (proved / outside C / undecided) over the first two states; return the stem."""
    if not proof_artifacts:
        return None
    boxes = {kind: box_arrays(proof_artifacts.get(kind)) for kind in PROOF_COLOURS}
    boxes = {k: v for k, v in boxes.items() if v is not None and len(v[0]) and v[0].shape[1] >= 2}
    if not boxes:
        return None
    dom = cert["claim"]["domain"]
    x_edges = np.linspace(dom["state_lo"][0], dom["state_hi"][0], MAX_PIXELS + 1)
    y_edges = np.linspace(dom["state_lo"][1], dom["state_hi"][1], MAX_PIXELS + 1)
    code = np.full((MAX_PIXELS, MAX_PIXELS), np.nan)
    # Later kinds paint over earlier ones: undecided boxes must stay visible however small.
    for value, kind in enumerate(("outside", "proved", "undecided")):
        if kind in boxes:
            code[_coverage_raster(*boxes[kind], x_edges, y_edges)] = value
    fig = Figure(figsize=(6.0, 4.8))
    ax = fig.add_subplot()
    cmap = ListedColormap([PROOF_COLOURS["outside"], PROOF_COLOURS["proved"], PROOF_COLOURS["undecided"]])
    ax.imshow(code.T, origin="lower", extent=(x_edges[0], x_edges[-1], y_edges[0], y_edges[-1]), aspect="auto",
              cmap=cmap, vmin=-0.5, vmax=2.5, interpolation="nearest")
    total = sum(len(v[0]) for v in boxes.values())
    if total <= 3000:  # outlines help on coarse partitions and would be a black smear on fine ones
        from matplotlib.collections import PatchCollection
        from matplotlib.patches import Rectangle

        rects = [Rectangle((a[0], a[1]), b[0] - a[0], b[1] - a[1]) for lo, hi in boxes.values() for a, b in zip(lo, hi)]
        ax.add_collection(PatchCollection(rects, facecolor="none", edgecolor="#333333", linewidths=0.2))
    if "undecided" in boxes and len(boxes["undecided"][0]) <= 5000:
        # Undecided boxes are often far below a pixel (a tangency); a ring at each centre keeps them in sight.
        centre = (boxes["undecided"][0] + boxes["undecided"][1]) / 2
        ax.plot(centre[:, 0], centre[:, 1], "o", markersize=9, markerfacecolor="none",
                markeredgecolor=PROOF_COLOURS["undecided"], markeredgewidth=1.5, zorder=4)
    handles = [Patch(facecolor=PROOF_COLOURS[k], label=f"{label} ({len(boxes[k][0]) if k in boxes else 0} boxes)")
               for k, label in (("proved", r"proved: $c \geq m$"), ("outside", r"outside C: $h_\theta < 0$"),
                                ("undecided", "undecided"))]
    handles += _mark_counterexamples(ax, cert)
    ax.set_xlim(x_edges[0], x_edges[-1])
    ax.set_ylim(y_edges[0], y_edges[-1])
    _labels(ax, cert)
    names = cert["system"]["state_names"]
    title = title + ("" if len(names) <= 2 else "\n(projection onto the first two states)")
    ax.set_title(title)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    return _save(fig, folder, stem)


def closed_loop_figure(plot: Callable[[], Any] | None, folder: Path) -> str | None:
    """Save the closed-loop figure that ``plot()`` draws (trajectories, u(t), h_theta(t)); return the stem.

    The study and its drawing belong to the filters (pcbf_verify.filters.study); the app hands the drawing
    over as a callable, so the report renders what it is given and imports no filter.
    """
    if plot is None:
        return None
    import matplotlib.pyplot as plt

    fig = plot()
    try:
        return _save(fig, folder, "closed_loop")
    finally:
        plt.close(fig)  # drawn through pyplot: close it, or every report leaks a figure


def numeric_series(history: Any) -> dict[str, np.ndarray]:
    """Return every numeric list of a history dict (nested dicts flattened as ``a.b``), finite values only kept."""
    found: dict[str, np.ndarray] = {}

    def visit(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for key, sub in value.items():
                visit(f"{prefix}.{key}" if prefix else str(key), sub)
            return
        if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
            value = value.tolist()
        if isinstance(value, (list, tuple)) and len(value) >= 1:
            if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                arr = np.asarray(value, dtype=float)
                if np.isfinite(arr).any():
                    found[prefix] = arr

    if isinstance(history, dict):
        visit("", history)
    return found


X_AXIS_KEYS = ("iteration", "iterations", "step", "steps", "epoch")


def training_figure(history: Any, folder: Path) -> str | None:
    """Plot every numeric series of the training history, one panel each; return the stem or None."""
    from matplotlib.ticker import MaxNLocator

    series = numeric_series(history)
    # An iteration counter is the x axis of the others, not a curve of its own.
    x_key = next((k for k in X_AXIS_KEYS if k in series), None)
    x_values = series.pop(x_key) if x_key else None
    if not series:
        return None
    names = list(series)[:16]
    cols = min(3, len(names))
    rows = math.ceil(len(names) / cols)
    fig = Figure(figsize=(3.2 * cols, 2.4 * rows))
    for k, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, k + 1)
        values = series[name]
        use_x = x_values is not None and len(x_values) == len(values)
        steps = x_values if use_x else np.arange(len(values))
        ax.plot(steps, values, marker="." if len(values) < 50 else None, linewidth=1.2)
        finite = values[np.isfinite(values)]
        # A log axis only where the series is positive and spans decades (losses); a fraction stays linear.
        if len(finite) and finite.min() > 0 and finite.max() / finite.min() > 100:
            ax.set_yscale("log")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel(x_key if use_x else "record", fontsize=8)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle("Training history (from the model file)", fontsize=10)
    fig.tight_layout()
    return _save(fig, folder, "training")


MAX_LOOP_TICKS = 40  # beyond this many rounds, label every k-th one only


def _loop_tick_label(row: dict) -> str:
    """The round's number; under it a scale check's factor (x0.98) or the kind of any other row."""
    if row["kind"] == "round":
        return str(row["round"])
    kind = row["kind"]
    if kind.startswith("scale "):
        kind = "\u00d7" + kind[len("scale "):]
    return f"{row['round']}\n{kind}"


def loop_figure(cert: dict, folder: Path) -> str | None:
    """Draw the learn-verify loop's rounds (coverage or area of C, min c, counterexamples, certified); return the stem."""
    loop = loop_record(cert)
    if loop is None or not loop["rounds"]:
        return None
    rows = loop["rounds"]
    x = np.arange(len(rows))
    with_kernel = any(r["coverage"] is not None for r in rows)
    size = np.array([np.nan if r["coverage"] is None else 100 * r["coverage"] for r in rows] if with_kernel
                    else [r["area_C"] for r in rows], dtype=float)
    min_c = np.array([np.nan if r["min_margin"] is None else r["min_margin"] for r in rows], dtype=float)
    cex = np.array([r["counterexamples"] for r in rows], dtype=float)
    certified = np.array([r["certified"] for r in rows], dtype=bool)
    held = loop_held_index(loop)
    growth = np.array(growth_rows(rows), dtype=bool)

    fig = Figure(figsize=(max(6.0, min(12.0, 0.45 * len(rows) + 3.0)), 5.2))
    top = fig.add_subplot(2, 1, 1)
    bottom = fig.add_subplot(2, 1, 2, sharex=top)
    top.plot(x, size, marker="o", color="#377eb8", linewidth=1.2, markersize=4)
    top.set_ylabel("coverage of K [%]" if with_kernel else "area of C", fontsize=9)
    bars = bottom.twinx()
    bars.bar(x, cex, width=0.6, color="#e41a1c", alpha=0.25)
    bars.set_ylabel("counterexamples", fontsize=9, color="#e41a1c")
    bars.tick_params(labelsize=7)
    bars.set_ylim(0, max(1.0, float(cex.max())) * 1.15)
    bottom.set_zorder(bars.get_zorder() + 1)  # the line over the bars of the twin axis
    bottom.patch.set_visible(False)
    bottom.plot(x, min_c, marker="o", color="#4d4d4d", linewidth=1.2, markersize=4)
    margin = loop.get("margin")
    bottom.axhline(0.0 if margin is None else margin, color="black", linewidth=0.8, linestyle="dashed")
    bottom.set_ylabel("min c on the grid", fontsize=9)
    for ax, values in ((top, size), (bottom, min_c)):
        for i in np.flatnonzero(growth):
            ax.axvspan(i - 0.5, i + 0.5, color="#ffd92f", alpha=0.18, linewidth=0, zorder=0)
        ok = certified & np.isfinite(values)
        ax.plot(x[ok], values[ok], "*", color="#4daf4a", markersize=13, markeredgecolor="#1b5e20", zorder=5)
        if held is not None and np.isfinite(values[held]):
            ax.plot([x[held]], [values[held]], "o", markersize=18, markerfacecolor="none", markeredgecolor="black",
                    markeredgewidth=1.5, zorder=6)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    step = max(1, math.ceil(len(rows) / MAX_LOOP_TICKS))
    bottom.set_xticks(x[::step], [_loop_tick_label(r) for r in rows[::step]], fontsize=7)
    top.tick_params(labelbottom=False)
    bottom.set_xlabel("round (in the order run)", fontsize=9)
    handles = [Line2D([], [], color="#377eb8", marker="o", markersize=4, label="coverage" if with_kernel else "area of C"),
               Line2D([], [], color="#4d4d4d", marker="o", markersize=4, label="min c"),
               Line2D([], [], color="black", linestyle="dashed", linewidth=0.8,
                      label=f"c = {0.0 if margin is None else margin:g} (loop margin)"),
               Patch(facecolor="#e41a1c", alpha=0.25, label="counterexamples"),
               Line2D([], [], linestyle="none", marker="*", color="#4daf4a", markeredgecolor="#1b5e20", markersize=11,
                      label="certified")]
    if held is not None:
        handles.append(Line2D([], [], linestyle="none", marker="o", markersize=12, markerfacecolor="none",
                              markeredgecolor="black", label="in the model file"))
    if growth.any():
        handles.append(Patch(facecolor="#ffd92f", alpha=0.35, label="growth round\n(after the first certificate)"))
    if any(r["kind"].startswith("scale ") for r in rows):
        handles.append(Line2D([], [], linestyle="none", label="\u00d7s: scale check, h \u2212 s\u00b2 MLP\u00b2"))
    top.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.12, 1.0), fontsize=8, frameon=False)
    top.set_title("Learn–verify loop (from the model file)", fontsize=10)
    return _save(fig, folder, "loop")


def _grid_kernel(grid_artifacts: dict | None):
    """The kernel indicator the grid check used (False: it used none), or None when it does not say."""
    if not isinstance(grid_artifacts, dict) or "kernel_indicator" not in grid_artifacts:
        return None
    return grid_artifacts["kernel_indicator"] or False


def make_figures(cert: dict, folder: Path, artifacts: dict[str, dict] | None = None, barrier=None,
                 history: Any = None, closed_loop_plot: Callable[[], Any] | None = None) -> list[str]:
    """Write every figure the inputs allow into ``folder``; return the stems written, in FIGURE_ORDER."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    artifacts = artifacts or {}
    written = [
        sets_figure(cert, barrier, folder, kernel=_grid_kernel(artifacts.get("grid"))),
        margin_figure(cert, artifacts.get("grid"), barrier, folder),
        proof_figure(cert, artifacts.get("proof"), folder),
        proof_figure(cert, artifacts.get("robust"), folder, stem="robust_proof",
                     title="Robust proof: boxes on the inflated set"),
        closed_loop_figure(closed_loop_plot, folder),
        training_figure(history, folder),
        loop_figure(cert, folder),
    ]
    return [stem for stem in written if stem]
