"""The learn-verify loop's record in a certificate: rows of an untrusted model file, cleaned and bounded."""

from __future__ import annotations

import math
from typing import Any

# ----------------------------------------------------------------------------- the learn-verify loop


MAX_LOOP_ROWS = 500  # a model file is untrusted: a hostile one must not blow up the report
_LOOP_TEXT_LIMIT = 40


def _loop_int(value: Any) -> int | None:
    """Return a non-negative integer (an integral float counts) or None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value if value >= 0 else None
    if isinstance(value, float) and math.isfinite(value) and value >= 0 and value == int(value):
        return int(value)
    return None


def _loop_float(value: Any) -> float | None:
    """Return a finite float or None (bools, strings, tensors and NaN are not numbers here)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _share(value: Any) -> float | None:
    """Return a finite float in [0, 1] (a share), or None."""
    value = _loop_float(value)
    return value if value is not None and 0.0 <= value <= 1.0 else None


def _loop_text(value: Any, limit: int = _LOOP_TEXT_LIMIT) -> str | None:
    """Return a one-line string of at most ``limit`` characters, or None."""
    if not isinstance(value, str) or not value.strip():
        return None
    return " ".join(value.split())[:limit]


def loop_round_summary(row: Any) -> dict | None:
    """Return one round of the loop record as plain JSON values, or None when the row is malformed.

    A row is kept when ``round`` and ``counterexamples`` are non-negative integers, ``area_C`` a
    finite number and ``certified`` a bool; ``kind`` defaults to "round" (files before scale
    checks); any other field that is not of its type becomes null.  Counterexample points are dropped.
    """
    if not isinstance(row, dict):
        return None
    index, count = _loop_int(row.get("round")), _loop_int(row.get("counterexamples"))
    area, certified = _loop_float(row.get("area_C")), row.get("certified")
    kind = _loop_text(row["kind"]) if "kind" in row else "round"
    if index is None or count is None or area is None or not isinstance(certified, bool) or kind is None:
        return None
    return {
        "round": index, "kind": kind, "seconds": _loop_float(row.get("seconds")), "area_C": area,
        "coverage": _loop_float(row.get("coverage")), "leak": _loop_float(row.get("leak")),
        "min_margin": _loop_float(row.get("min_margin")), "counterexamples": count,
        "proof": _loop_text(row.get("proof")), "edge": _loop_text(row.get("edge")),
        "undecided_boxes": _loop_int(row.get("undecided_boxes")), "certified": certified,
        "train_margin": _loop_float(row.get("train_margin")),
        "finetune_steps": _loop_int(row.get("finetune_steps")),
        "required_in_C": _share(row.get("required_in_C")),
    }


def loop_summary(loop: Any) -> dict | None:
    """Return the compact learn-verify loop record for the certificate, or None when the file has none.

    ``rounds`` keeps the well-formed rows (at most MAX_LOOP_ROWS), ``skipped_rows`` counts the
    others, ``best_round``/``best_kind``/``best_area_C`` name the certified round whose network the
    file holds (None when no round certified), ``margin`` is the margin the loop certified against.
    """
    if not isinstance(loop, dict) or "rounds" not in loop:
        return None
    rows = loop["rounds"] if isinstance(loop["rounds"], (list, tuple)) else []
    kept = [r for r in map(loop_round_summary, rows[:MAX_LOOP_ROWS]) if r is not None]
    skipped = len(rows) - len(kept)
    best = loop.get("best")
    best_round = _loop_int(best.get("round")) if isinstance(best, dict) else None
    best_kind = _loop_text(best.get("kind")) if isinstance(best, dict) and best_round is not None else None
    best_area = _loop_float(best.get("area_C")) if isinstance(best, dict) and best_round is not None else None
    config = loop.get("config")
    margin = _loop_float(config.get("margin")) if isinstance(config, dict) else None
    return {"rounds": kept, "skipped_rows": skipped, "best_round": best_round, "best_kind": best_kind,
            "best_area_C": best_area, "margin": margin}


MAX_EVENTS = 50
_EVENT_TEXT_LIMIT = 400


def training_events(history: Any) -> list[dict]:
    """The training history's events (C collapsed, shrank, or the loop stopped on it), cleaned and bounded.

    Each kept event has a non-negative integer ``step``, a short ``kind``, C's fraction of S's samples in [0, 1]
    (or null), the ``remedy`` applied and the ``message`` pcbf-train printed; malformed entries are left out.
    """
    events = history.get("collapses") if isinstance(history, dict) else None
    if not isinstance(events, (list, tuple)):
        return []
    kept = []
    for event in events[:MAX_EVENTS]:
        if not isinstance(event, dict):
            continue
        step, kind = _loop_int(event.get("step")), _loop_text(event.get("kind"))
        message = _loop_text(event.get("message"), _EVENT_TEXT_LIMIT)
        if step is None or kind is None or message is None:
            continue
        fraction = _loop_float(event.get("volume_fraction"))
        kept.append({"step": step, "kind": kind,
                     "volume_fraction": fraction if fraction is not None and 0 <= fraction <= 1 else None,
                     "remedy": _loop_text(event.get("remedy"), 120), "message": message})
    return kept


def events_record(cert: dict) -> list[dict]:
    """The certificate's training events, re-cleaned (a certificate is read back from disk)."""
    model = cert.get("model") if isinstance(cert, dict) else None
    training = model.get("training") if isinstance(model, dict) else None
    events = training.get("events") if isinstance(training, dict) else None
    return training_events({"collapses": events})


def loop_record(cert: dict) -> dict | None:
    """Return the certificate's learn-verify loop entry with only well-formed rounds, or None when it has none."""
    model = cert.get("model") if isinstance(cert, dict) else None
    if not isinstance(model, dict):
        return None
    training = model.get("training")
    loop = training.get("loop") if isinstance(training, dict) else None
    if not isinstance(loop, dict):
        return None
    rows = loop.get("rounds") if isinstance(loop.get("rounds"), list) else []
    kept = [r for r in map(loop_round_summary, rows) if r is not None]
    skipped = _loop_int(loop.get("skipped_rows")) or 0
    best_round = _loop_int(loop.get("best_round"))
    return {"rounds": kept, "skipped_rows": skipped + len(rows) - len(kept), "best_round": best_round,
            "best_kind": _loop_text(loop.get("best_kind")) if best_round is not None else None,
            "best_area_C": _loop_float(loop.get("best_area_C")) if best_round is not None else None,
            "margin": _loop_float(loop.get("margin"))}


def growth_rows(rounds: list[dict]) -> list[bool]:
    """Which rows are growth rounds: rounds run after the first certified round (pcbf_verify.app.loop: _grow)."""
    first = next((i for i, r in enumerate(rounds) if r["kind"] == "round" and r["certified"]), None)
    return [first is not None and i > first and r["kind"] == "round" for i, r in enumerate(rounds)]


def loop_held_index(loop: dict) -> int | None:
    """Return the position in ``loop["rounds"]`` of the certified row whose network the model file holds, or None.

    Several rows may share a round number (a round and the scale checks after it): the row of
    ``best_kind`` wins where the file names it, then the one whose area of C is the file's best area,
    else the certified row of that round with the largest C.
    """
    best = loop.get("best_round")
    if best is None:
        return None
    rows = [(i, r) for i, r in enumerate(loop["rounds"]) if r["round"] == best and r["certified"]]
    if loop.get("best_kind") is not None:
        rows = [(i, r) for i, r in rows if r["kind"] == loop["best_kind"]] or rows
    target = loop.get("best_area_C")
    if target is not None:
        return min(rows, key=lambda item: abs(item[1]["area_C"] - target))[0] if rows else None
    return max(rows, key=lambda item: item[1]["area_C"])[0] if rows else None
