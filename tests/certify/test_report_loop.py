"""The learn-verify loop in the report: certificate entry, appendix table and figure, hostile loop records."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import certify.figures as figures
from certify.appendix import render_appendix
from certify.certificate import validate_certificate
from certify.loop_record import MAX_LOOP_ROWS, growth_rows, loop_record, loop_summary
from certify.report import figure_names_in, regenerate_appendix, write_report
from pcbf_verify import NeuralBarrier, get_system
from pcbf_verify.app.certify_cmd import certify_main, model_info_for
from pcbf_verify.checkpoint import load_model, save_model

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "reports" / "double_integrator"
ROW_KEYS = ("round", "seconds", "area_C", "coverage", "leak", "min_margin", "counterexamples", "proof", "edge",
            "undecided_boxes", "certified", "train_margin")


@pytest.fixture(scope="module")
def example():
    """The committed double-integrator model (written by pcbf-train --rounds) and its loop record."""
    loaded = load_model(EXAMPLE / "model.pt")
    assert len(loaded.payload["loop"]["rounds"]) >= 2  # the example must exercise a real loop
    return loaded


def base_certificate() -> dict:
    """The committed certificate of the example without its loop entry (each test adds the one it needs)."""
    cert = json.loads((EXAMPLE / "certificate.json").read_text(encoding="utf-8"))
    cert["model"].get("training", {}).pop("loop", None)
    return cert


def with_loop(loop) -> dict:
    cert = base_certificate()
    summary = loop_summary(loop)
    if summary is not None:
        cert["model"]["training"]["loop"] = summary
    validate_certificate(cert)
    return cert


def loop_table(md: str) -> list[list[str]]:
    """Return the body rows of the first table after the loop heading in the Markdown appendix."""
    lines = md[md.index("## Learn–verify loop"):].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| round |"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip().strip("*") for cell in line.strip("|").split("|")])
    return rows


def close(text: str, value: float | None) -> bool:
    """Return whether a table cell shows ``value`` to the 4 significant digits the report prints."""
    if value is None:
        return text == "n/a"
    return math.isclose(float(text), value, rel_tol=6e-4, abs_tol=1e-12)


def test_certificate_entry_equals_the_model_file(example):
    info = model_info_for(example, EXAMPLE / "model.pt")
    loop = info["training"]["loop"]
    raw = example.payload["loop"]
    assert len(loop["rounds"]) == len(raw["rounds"]) and loop["skipped_rows"] == 0
    for got, row in zip(loop["rounds"], raw["rounds"]):
        assert {k: got[k] for k in ROW_KEYS} == {k: row[k] for k in ROW_KEYS}
        assert got["kind"] == row.get("kind", "round") and "counterexample_points" not in got
    assert loop["best_round"] == raw["best"]["round"] and loop["best_area_C"] == raw["best"]["area_C"]
    cert = base_certificate()
    cert["model"]["training"] = info["training"]
    validate_certificate(cert)
    assert json.loads(json.dumps(cert, allow_nan=False)) == cert  # plain JSON all through


def test_appendix_table_and_sentence_equal_the_model_file(example):
    raw = example.payload["loop"]
    md, tex = render_appendix(with_loop(raw), ["sets", "training", "loop"])
    rows = loop_table(md)
    assert len(rows) == len(raw["rounds"])
    first = next(i for i, r in enumerate(raw["rounds"]) if r.get("kind", "round") == "round" and r["certified"])
    for i, (cells, row) in enumerate(zip(rows, raw["rounds"])):
        rnd, kind, cov, leak, min_c, cex, proof, certified, seconds, train_m = cells
        grown = i > first and row.get("kind", "round") == "round"  # a growth round: after the first certificate
        assert int(rnd) == row["round"] and kind == ("growth" if grown else row.get("kind", "round"))
        assert close(cov, None if row["coverage"] is None else 100 * row["coverage"]) and close(leak, row["leak"])
        assert close(min_c, row["min_margin"]) and int(cex) == row["counterexamples"] and proof == row["proof"]
        assert certified.startswith("yes" if row["certified"] else "no")
        assert math.isclose(float(seconds), row["seconds"], abs_tol=0.006) and close(train_m, row["train_margin"])
    best = raw["best"]["round"]
    held = [cells for cells in rows if cells[7] == "yes (in file)"]
    assert [int(c[0]) for c in held] == [best]
    kind = next(r.get("kind", "round") for r in raw["rounds"] if r["round"] == best)
    named = f"round {best}" if kind == "round" else f"round {best} ({kind})"
    assert f"holds the network certified in {named}:" in md
    assert f"coverage {100 * raw['best']['coverage']:.4g} % of the kernel" in md
    # The same section in LaTeX, with its figure, placed after the training figure.
    assert "\\subsection*{Learn--verify loop}" in tex and "figures/loop.pdf" in tex
    assert tex.index("figures/training.pdf") < tex.index("figures/loop.pdf") < tex.index("Reproducibility")
    assert md.count("figures/loop.png") == 1
    # The settings row of the model table does not repeat the rounds.
    assert '"loop"' not in md.split("## Checks")[0]


def test_loop_figure_draws_the_rounds(example, tmp_path, monkeypatch):
    raw = copy.deepcopy(example.payload["loop"])
    # The train/fine-tune rounds up to the first certificate, then one scale check as the loop records it,
    # numbered on; the file's best names it.
    rounds = [r for r in raw["rounds"] if r.get("kind", "round") == "round"]
    cut = next(i for i, r in enumerate(rounds) if r["certified"])
    raw["rounds"] = rounds[: cut + 1]
    scaled = {**raw["rounds"][-1], "kind": "scale 0.995", "round": raw["rounds"][-1]["round"] + 1,
              "area_C": raw["rounds"][-1]["area_C"] + 0.5, "coverage": 0.975}
    raw["rounds"].append(scaled)
    raw["best"] = {**raw["best"], "round": scaled["round"], "area_C": scaled["area_C"], "coverage": scaled["coverage"]}
    cert = with_loop(raw)
    drawn = {}
    original = figures._save
    monkeypatch.setattr(figures, "_save", lambda fig, folder, stem: drawn.setdefault(stem, fig) and original(fig, folder, stem))
    assert figures.loop_figure(cert, tmp_path) == "loop"
    assert (tmp_path / "loop.png").stat().st_size > 0 and (tmp_path / "loop.pdf").read_bytes()[:4] == b"%PDF"
    top, bottom = drawn["loop"].axes[:2]
    # The first line of each panel is the series itself: coverage in % and min c, one point per row.
    np.testing.assert_allclose(top.lines[0].get_ydata(), [100 * r["coverage"] for r in raw["rounds"]])
    np.testing.assert_allclose(bottom.lines[0].get_ydata(), [r["min_margin"] for r in raw["rounds"]])
    bars = [a for a in drawn["loop"].axes if a.patches]
    np.testing.assert_allclose([p.get_height() for p in bars[0].patches], [r["counterexamples"] for r in raw["rounds"]])
    stars = [line for line in top.lines if line.get_marker() == "*"]
    certified = [i for i, r in enumerate(raw["rounds"]) if r["certified"]]
    assert list(stars[0].get_xdata()) == certified
    ring = [line for line in top.lines if line.get_marker() == "o" and line.get_linestyle() == "None"]
    assert list(ring[0].get_xdata()) == [len(raw["rounds"]) - 1]  # the scaled network is the one in the file
    labels = [t.get_text() for t in bottom.get_xticklabels()]
    assert labels[-1] == f"{scaled['round']}\n\u00d70.995" and labels[0] == str(raw["rounds"][0]["round"])
    assert not any(a.patches for a in (top, bottom))  # no growth rounds here: no shaded span
    md, _ = render_appendix(cert, ["loop"])
    assert f"certified in round {scaled['round']} (scale 0.995)" in md and "1 further check(s) (scale 0.995)" in md


def test_no_loop_no_section_and_no_figure(tmp_path):
    torch.manual_seed(0)
    barrier = NeuralBarrier(get_system("double_integrator"), hidden=(4,))
    path = tmp_path / "plain.pt"
    save_model(path, barrier, {"iterations": 3}, {"iteration": [0, 1, 2], "loss_vol": [1.0, 0.5, 0.2]})
    info = model_info_for(load_model(path), path)
    assert "loop" not in info["training"]
    cert = base_certificate()
    cert["model"]["training"] = info["training"]
    validate_certificate(cert)
    assert loop_record(cert) is None
    folder = write_report(cert, tmp_path / "report", history={"loss": [1.0, 0.1]})
    assert "loop" not in figure_names_in(folder) and "training" in figure_names_in(folder)
    assert "Learn–verify loop" not in (folder / "appendix.md").read_text()
    assert "Learn--verify loop" not in (folder / "appendix.tex").read_text()


GOOD = {"round": 0, "seconds": 1.5, "area_C": 50.0, "coverage": 0.8, "leak": 0.0, "min_margin": -0.01,
        "counterexamples": 4, "proof": "not run", "edge": "not run", "undecided_boxes": 0, "certified": False,
        "train_margin": 0.005, "counterexample_points": [[0.0, 0.0]]}


def hostile_rows() -> tuple[list, list[int]]:
    """Return rows of a damaged loop record and the indices of those that must survive."""
    rows = [
        GOOD,  # kept
        "not a row", None, [1, 2], 7,
        {**GOOD, "round": float("nan")}, {**GOOD, "round": -1}, {**GOOD, "round": "3"}, {**GOOD, "round": True},
        {**GOOD, "counterexamples": 2.5}, {**GOOD, "area_C": float("inf")}, {**GOOD, "area_C": None},
        {**GOOD, "certified": "yes"}, {**GOOD, "kind": 5}, {**GOOD, "kind": "  "},
        {k: v for k, v in GOOD.items() if k != "area_C"},
        # kept, with the damaged optional fields as n/a:
        {**GOOD, "round": 1, "coverage": "high", "min_margin": float("nan"), "leak": torch.tensor(1.0),
         "seconds": float("-inf"), "proof": 3, "undecided_boxes": -2, "train_margin": [1], "kind": "x" * 500,
         "finetune_steps": -3, "required_in_C": 5.0},
        {**GOOD, "round": 2.0, "certified": True, "proof": "passed", "edge": "passed", "counterexamples": 0,
         "finetune_steps": 75, "required_in_C": 1.0},  # kept
    ]
    return rows, [0, 16, 17]


def test_malformed_rows_are_skipped_and_nothing_crashes(tmp_path):
    rows, kept = hostile_rows()
    summary = loop_summary({"rounds": rows, "best": {"round": 2, "area_C": 50.0}, "config": {"margin": "zero"}})
    assert [r["round"] for r in summary["rounds"]] == [0, 1, 2] and summary["skipped_rows"] == len(rows) - len(kept)
    damaged = summary["rounds"][1]
    assert all(damaged[k] is None for k in ("coverage", "min_margin", "leak", "seconds", "proof", "undecided_boxes",
                                            "train_margin", "finetune_steps", "required_in_C"))
    assert summary["rounds"][0]["finetune_steps"] is None and summary["rounds"][2]["finetune_steps"] == 75
    assert summary["rounds"][2]["required_in_C"] == 1.0  # a share: 5.0 above is not one
    assert len(damaged["kind"]) <= 40 and summary["margin"] is None and summary["best_round"] == 2
    cert = with_loop({"rounds": rows, "best": {"round": 2, "area_C": 50.0}})
    folder = write_report(cert, tmp_path / "report")
    md = (folder / "appendix.md").read_text()
    assert f"{len(rows) - len(kept)} malformed row(s)" in md and len(loop_table(md)) == 3
    assert "loop" in figure_names_in(folder)
    # Loop records that are not records at all: no section, or an empty one, never an exception.
    for loop in (None, "loop", [GOOD], {"best": None}, {"rounds": "many"}, {"rounds": [None] * 3, "best": "x"},
                 {"rounds": [], "best": {"round": "one"}, "config": None}):
        cert = with_loop(loop)
        md, tex = render_appendix(cert, [])
        assert figures.loop_figure(cert, tmp_path) is None
        if isinstance(loop, dict) and "rounds" in loop:
            assert "no well-formed round" in md and "\\subsection*{Learn--verify loop}" in tex
        else:
            assert "Learn–verify loop" not in md
    # A certified round named in "best" that the record does not hold is said, not invented.
    md, _ = render_appendix(with_loop({"rounds": [GOOD], "best": {"round": 9}}), [])
    assert "names round 9 as its certified round, but the record holds no certified row" in md
    # Too many rows: the report keeps the first MAX_LOOP_ROWS.
    summary = loop_summary({"rounds": [{**GOOD, "round": i} for i in range(MAX_LOOP_ROWS + 5)], "best": None})
    assert len(summary["rounds"]) == MAX_LOOP_ROWS and summary["skipped_rows"] == 5


def test_pcbf_certify_on_the_example_and_on_a_hostile_loop(example, tmp_path, capsys):
    fast = ["--grid", "80", "--starts", "2", "--proof-seconds", "60", "--no-closed-loop", "--quiet"]
    out = tmp_path / "report"
    assert certify_main([str(EXAMPLE / "model.pt"), "--out", str(out), *fast]) == 0
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["model"]["training"]["loop"]["best_round"] == example.payload["loop"]["best"]["round"]
    assert (out / "figures" / "loop.png").is_file() and "## Learn–verify loop" in (out / "appendix.md").read_text()
    before = (out / "appendix.md").read_text()
    regenerate_appendix(out)  # the section is rendered from certificate.json and the figures alone
    assert (out / "appendix.md").read_text() == before
    # The same network with a damaged loop record: certified as before, the bad rows left out.
    hostile = tmp_path / "hostile.pt"
    payload = torch.load(EXAMPLE / "model.pt", weights_only=True)
    rows, _ = hostile_rows()
    rows = [copy.deepcopy(r) for r in rows]  # rows share GOOD's lists, and load_model refuses shared objects
    payload["loop"] = {**payload["loop"], "rounds": rows, "best": {"round": "3"}}
    torch.save(payload, hostile)
    capsys.readouterr()
    out2 = tmp_path / "report2"
    assert certify_main([str(hostile), "--out", str(out2), *fast]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err and "error" not in err
    md = (out2 / "appendix.md").read_text()
    assert "malformed row(s)" in md and "does not name the round whose network" in md
    assert json.loads((out2 / "certificate.json").read_text())["model"]["training"]["loop"]["best_round"] is None


def test_without_a_kernel_the_loop_shows_the_area_of_c(tmp_path, monkeypatch):
    rows = [{**GOOD, "round": i, "coverage": None, "leak": None, "area_C": 10.0 + i} for i in range(3)]
    cert = with_loop({"rounds": rows, "best": None})
    md, _ = render_appendix(cert, ["loop"])
    table = loop_table(md)
    assert "| round | kind | area of C | min c |" in md and "coverage %" not in md
    assert [float(r[2]) for r in table] == [10.0, 11.0, 12.0]
    assert "No round of the loop certified its network; the model file holds the network that the last round (round 2)" in md
    drawn = {}
    monkeypatch.setattr(figures, "_save", lambda fig, folder, stem: drawn.setdefault(stem, fig) and stem)
    assert figures.loop_figure(cert, tmp_path) == "loop"
    top = drawn["loop"].axes[0]
    assert top.get_ylabel() == "area of C"
    np.testing.assert_allclose(top.lines[0].get_ydata(), [10.0, 11.0, 12.0])


def test_loop_figure_shades_the_growth_rounds(example, tmp_path, monkeypatch):
    """Rounds after the first certified round are growth rounds (pcbf_verify.app.loop: _grow): shaded, in the legend."""
    raw = copy.deepcopy(example.payload["loop"])
    rounds = [r for r in raw["rounds"] if r.get("kind", "round") == "round"]
    cut = next(i for i, r in enumerate(rounds) if r["certified"])
    last = rounds[cut]
    grown = [{**last, "round": last["round"] + k, "certified": k == 2, "area_C": last["area_C"] + k} for k in (1, 2)]
    raw["rounds"] = rounds[: cut + 1] + grown
    raw["best"] = {**raw["best"], "round": grown[-1]["round"], "area_C": grown[-1]["area_C"]}
    cert = with_loop(raw)
    drawn = {}
    original = figures._save
    monkeypatch.setattr(figures, "_save", lambda fig, folder, stem: drawn.setdefault(stem, fig) and original(fig, folder, stem))
    assert figures.loop_figure(cert, tmp_path) == "loop"
    top, bottom = drawn["loop"].axes[:2]
    assert growth_rows(loop_record(cert)["rounds"]) == [False] * (cut + 1) + [True, True]
    for ax in (top, bottom):
        spans = [p.get_x() for p in ax.patches]
        assert spans == pytest.approx([cut + 0.5, cut + 1.5])
    legend = [t.get_text() for t in top.get_legend().get_texts()]
    assert any(t.startswith("growth round") for t in legend)
