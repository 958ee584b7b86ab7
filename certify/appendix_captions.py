"""Figure captions of the appendix: what each figure draws and, from the certificate's numbers, what to see in it."""

from __future__ import annotations

import math
from typing import Any

from certify.render import GEQ, H_THETA, N, Seg, T


def check_of(cert: dict, name: str) -> dict | None:
    """Return the first check of that name in the certificate, or None."""
    return next((c for c in cert.get("checks", []) if isinstance(c, dict) and c.get("name") == name), None)


def figures_of(cert: dict, name: str) -> dict:
    """Return the figures of a check (an empty dict when the check or its figures are missing)."""
    check = check_of(cert, name) or {}
    return check.get("figures") if isinstance(check.get("figures"), dict) else {}


def number(value: Any) -> float | None:
    """Return ``value`` as a finite float, or None for anything else (flags included)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def kernel_words(cert: dict) -> str | None:
    """Return words for the kernel the coverage (and the set figure) used, or None when no kernel was used."""
    cov = cert.get("coverage") or {}
    source = cov.get("ground_truth") if isinstance(cov.get("ground_truth"), dict) else None
    if source is None:  # certificates written before the source was recorded knew only closed forms
        return "the analytic viability kernel" if cert["system"].get("kernel_description") else None
    if source.get("source") == "hj":
        grid = source.get("grid")
        shape = "x".join(str(g) for g in grid) if isinstance(grid, list) and grid else "?"
        return f"the HJ viability kernel ({shape} grid)"
    return "the analytic viability kernel" if source.get("source") == "analytic" else None


def _slice_note(cert: dict) -> list[Seg]:
    names = cert["system"]["state_names"]
    if len(names) <= 2:
        return []
    dom = cert["claim"]["domain"]
    centre = [(a + b) / 2 for a, b in zip(dom["state_lo"], dom["state_hi"])]
    return [T(f" This is a 2-D slice through {names[0]} and {names[1]}, with "
              + ", ".join(f"{n} = {c:.4g}" for n, c in zip(names[2:], centre[2:]))
              + " (the centre of X); it does not show all of C.")]


def _cex_note(cert: dict) -> list[Seg]:
    n = len(cert.get("counterexamples") or [])
    return [T(" No cross: no counterexample was confirmed.")] if n == 0 else \
        [T(" Crosses: the "), N(n), T(" confirmed counterexample(s).")]


def _sets_caption(cert: dict) -> list[Seg]:
    words = kernel_words(cert)
    segs = [T("The true safe set S (solid), {h "), GEQ, T(" 0} (dashed), C = {"), H_THETA, T(" "), GEQ,
            T(" 0} (filled)"), T(f", {words} (dotted)" if words else ""), T(" and the counterexamples (crosses), if any.")]
    cov = cert.get("coverage") or {}
    coverage, leak = number(cov.get("coverage")), number(cov.get("leak"))
    if words and coverage is not None:
        segs += [T(" The filled set should lie inside the dotted curve and fill it: it covers "), N(100 * coverage),
                 T(" % of the kernel")]
        if leak is not None:
            segs += [T(", and no grid point of C lies outside it (leak 0).")] if leak == 0 else \
                [T(", and a volume "), N(leak), T(" of C lies outside it (the leak).")]
        else:
            segs.append(T("."))
    return segs + _cex_note(cert) + _slice_note(cert)


def _margin_caption(cert: dict) -> list[Seg]:
    segs = [T("The margin c(x) = max over the input vertices of the condition, on C only (blank outside C, its edge "
              "dashed); the black line is c = m where c drops below it; crosses mark counterexamples.")]
    low, margin = number(figures_of(cert, "grid").get("min_margin")), number(cert["claim"].get("margin"))
    if low is not None and margin is not None:
        segs += [T(" The claim asks c "), GEQ, T(" m = "), N(margin), T(" on all of C; the smallest c on the grid is "),
                 N(low), T(", so no black line is drawn." if low >= margin else
                                         ", below m: the black line encloses where c < m.")]
    return segs + _slice_note(cert)


def _proof_caption(cert: dict, name: str = "proof") -> list[Seg]:
    f = figures_of(cert, name)
    if name == "robust":  # the robust check keeps its proof's figures under "proof"
        f = f.get("proof") if isinstance(f.get("proof"), dict) else {}
    segs: list[Seg] = []
    proved, outside, undecided = (number(f.get(k)) for k in ("proved_boxes", "outside_boxes", "undecided_boxes"))
    if proved is not None and undecided is not None:
        segs += [T(" Here "), N(int(proved)), T(" box(es) are proved, "), N(int(outside or 0)), T(" lie outside and "),
                 N(int(undecided)), T(" are undecided")]
        segs.append(T(": no red box, every box that meets the set was proved." if undecided == 0 else
                      ": the red boxes are where the proof stopped."))
    if len(cert["system"]["state_names"]) > 2:
        segs.append(T(" Boxes are projected onto the first two states."))
    return segs


def _flight_caption(loop: dict) -> list[Seg]:
    outcome = (loop.get("flight") or {}).get("outcome") or {}
    segs = [T("The obstacle flight: top view of the paths past the obstacle (grey; dashed: inflated by 0.25 m, the "
              "edge of S) to the goal (star), and the distance to the obstacle over time; CBF-QP blue, unfiltered red.")]
    qp, raw = outcome.get("cbf_qp") or {}, outcome.get("unfiltered") or {}
    if isinstance(qp.get("collisions"), int) and isinstance(raw.get("collisions"), int):
        segs.append(T(f" Of {loop.get('trajectories')} starts, {qp['collisions']} filtered and {raw['collisions']} "
                      "unfiltered paths reach the obstacle (distance 0)."))
    return segs


def _closed_loop_caption(cert: dict) -> list[Seg]:
    if (cert.get("closed_loop") or {}).get("flight"):
        return _flight_caption(cert["closed_loop"])
    kernel = [T(", and the analytic viability kernel (purple, dashed)")] if cert["system"].get("kernel_description") else []
    segs = [T("Closed loop, one row per filter and desired input: trajectories over S (black) and C (green)"), *kernel,
            T("; the input against its limits (red, dashed); "), H_THETA,
            T(" along the trajectories with the tolerance below 0 (red, dotted).")]
    rows = [r for r in (cert.get("closed_loop") or {}).get("rows", []) if isinstance(r, dict)]
    qp = [r for r in rows if r.get("filter") == "cbf_qp"]
    total = sum(r["trajectories"] for r in qp if isinstance(r.get("trajectories"), int))
    left = [number(r.get("left_C")) for r in qp]
    if qp and None not in left:
        gone = sum(round(f * r["trajectories"]) for f, r in zip(left, qp) if isinstance(r.get("trajectories"), int))
        segs += [T(" Under the CBF-QP rows "), H_THETA, T(" should stay above the dotted line: "),
                 T(f"{gone} of {total} CBF-QP trajectories left C.")]
    return segs


def figure_caption(stem: str, cert: dict) -> list[Seg]:
    """Return the caption of a figure: what it draws, then what its numbers say to look for."""
    names = cert["system"]["state_names"]
    if stem == "sets" and len(names) == 1:
        return [T("Along the single state: h (dashed), "), H_THETA, T(" and c on C; C shaded blue, S grey; the black "
                  "line is c = m and crosses mark counterexamples at their value of c.")]
    if stem == "sets":
        return _sets_caption(cert)
    if stem == "margin":
        return _margin_caption(cert)
    if stem == "proof":
        return [T("Boxes of the interval branch-and-bound: proved (green: c "), GEQ, T(" m on the whole box), outside C "
                  "(grey: "), H_THETA, T(" < 0 on the whole box) and undecided (red, drawn on top at least one pixel "
                  "each, ringed when few)."), *_proof_caption(cert)]
    if stem == "training":
        records = number(((cert.get("model") or {}).get("training") or {}).get("records"))
        count = [] if records is None else [T(" ("), N(int(records)), T(" records)")]
        return [T("Training history from the model file: every numeric series it records, by record index"), *count,
                T(". The losses should settle by the last records.")]
    if stem == "loop":
        return [T("Learn–verify loop, one point per round in the order run (scale checks labelled by their factor, "
                  "×s): coverage of the viability kernel, or the area of C where no kernel is known (top); the "
                  "smallest c on the loop's grid and the number of counterexamples (bottom). Filled stars mark "
                  "certified rounds, the ring the round whose network the model file holds, yellow bands the growth "
                  "rounds after the first certificate.")]
    if stem == "robust_proof":
        level = (cert.get("robust") or {}).get("level")
        return [T("Boxes of the robust proof on the inflated set {"), H_THETA, T(" "), GEQ, T(" "), N(level),
                T("}: proved (green: c > 0 on the whole box), outside the inflated set (grey: "), H_THETA,
                T(" below the level on the whole box) and undecided (red)."), *_proof_caption(cert, "robust")]
    if stem == "closed_loop":
        return _closed_loop_caption(cert)
    return [T(f"Figure {stem}.")]
