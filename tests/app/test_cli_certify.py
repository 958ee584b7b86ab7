"""pcbf-certify: exit codes, one-line errors with no report folder, clean --json, and a real refuted model."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import certify.figures
import certify.run
from certify.certificate import validate_certificate
from pcbf_verify import NeuralBarrier, get_system, save_model
from pcbf_verify.app.certify_cmd import certify_main, summary_line
from pcbf_verify.app.common import run_guarded
from pcbf_verify.errors import InputError

REPO = Path(__file__).resolve().parents[2]
FAST = ["--grid", "60", "--starts", "2", "--proof-boxes", "500", "--proof-seconds", "2"]


def zero_barrier(system=None) -> NeuralBarrier:
    """h_theta = h exactly (last layer zeroed): the double integrator's S is not invariant, so this is invalid."""
    torch.manual_seed(0)
    barrier = NeuralBarrier(system or get_system("double_integrator"), hidden=(8, 8))
    with torch.no_grad():
        barrier.mlp.layers[-1].weight.zero_()
        barrier.mlp.layers[-1].bias.zero_()
    return barrier


HISTORY = {"loss": [1.0, 0.4, 0.05], "volume_fraction": [0.3, 0.5, 0.6]}


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("model") / "di.pt"
    save_model(path, zero_barrier(), {"method": "linear", "seed": 0}, HISTORY)
    return path


class Evil:
    """A pickle payload that creates a file when unpickled without restrictions."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _bad_inputs(tmp: Path, model: Path) -> dict[str, list[str]]:
    """Return {case: argv} for inputs that must give exit 2; files are created in ``tmp``."""
    (tmp / "adir").mkdir()
    data = model.read_bytes()
    (tmp / "truncated.pt").write_bytes(data[: len(data) // 2])
    (tmp / "notes.pt").write_text("this is a text file, not a model\n")
    torch.save({"format": "someone-elses-model", "version": 1}, tmp / "foreign.pt")
    torch.save({"payload": Evil(tmp / "MARKER")}, tmp / "evil.pt")
    torch.save({"payload": Evil(tmp / "MARKER")}, tmp / "evil4.pt", pickle_protocol=4)
    with open(tmp / "evil.pkl", "wb") as handle:
        pickle.dump(Evil(tmp / "MARKER"), handle)
    system = get_system("double_integrator")
    object.__setattr__(system, "reference", "no.such:thing")  # a model that names a user system that is not there
    save_model(tmp / "user.pt", zero_barrier(system), {}, {})
    (tmp / "foreign_dir").mkdir()
    (tmp / "foreign_dir" / "paper.tex").write_text("keep me")
    m = str(model)
    return {
        "missing": [str(tmp / "nope.pt")],
        "directory": [str(tmp / "adir")],
        "truncated": [str(tmp / "truncated.pt")],
        "text": [str(tmp / "notes.pt")],
        "wrong_tag": [str(tmp / "foreign.pt")],
        "hostile_torch": [str(tmp / "evil.pt")],
        "hostile_pickle": [str(tmp / "evil.pkl")],
        "hostile_protocol_4": [str(tmp / "evil4.pt")],
        "negative_grid": [m, "--grid", "-5"],
        "unknown_flag": [m, "--frobnicate"],
        "no_model": [],
        "bad_margin": [m, "--margin", "nan"],
        "bad_beta": [m, "--beta", "2"],
        "bad_accept": [m, "--accept", "everything"],
        "unknown_user_system": [str(tmp / "user.pt"), "--system", "no.such:thing"],
        "untrusted_user_system": [str(tmp / "user.pt")],
        "system_not_in_model": [m, "--system", "no.such:thing"],
        "foreign_out_dir": [m, "--out", str(tmp / "foreign_dir")],
    }


CASES = ["missing", "directory", "truncated", "text", "wrong_tag", "hostile_torch", "hostile_pickle", "hostile_protocol_4", "negative_grid",
         "unknown_flag", "no_model", "bad_margin", "bad_beta", "bad_accept", "unknown_user_system",
         "untrusted_user_system", "system_not_in_model", "foreign_out_dir"]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_one_line_exit_2_and_no_report(case, tmp_path, model_file, capsys):
    argv = _bad_inputs(tmp_path, model_file)[case]
    before = sorted(p.name for p in tmp_path.iterdir())
    model_dir_before = sorted(p.name for p in model_file.parent.iterdir())
    code = certify_main(argv)
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("pcbf-certify: error: "), err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no report folder, no marker, no temp folder
    assert sorted(p.name for p in model_file.parent.iterdir()) == model_dir_before
    assert not (tmp_path / "MARKER").exists()
    if case == "foreign_out_dir":
        assert (tmp_path / "foreign_dir" / "paper.tex").read_text() == "keep me"


MUTATIONS = {
    "activation_list": lambda p: p["architecture"].__setitem__("activation", ["tanh"]),
    "fingerprint": lambda p: p["system"].__setitem__("fingerprint", "0" * 64),
    "shape": lambda p: p["state_dict"].__setitem__("layers.0.weight", torch.zeros(3, 3, dtype=torch.float64)),
    "nan_weights": lambda p: p["state_dict"].__setitem__(next(iter(p["state_dict"])), torch.full_like(next(iter(p["state_dict"].values())), float("nan"))),
    "missing_key": lambda p: p.pop("normalization"),
    "version": lambda p: p.__setitem__("version", 99),
    "params": lambda p: p["system"].__setitem__("params", {"bogus": 1}),
}


@pytest.mark.parametrize("name", sorted(MUTATIONS))
def test_corrupted_payloads_are_one_line(name, tmp_path, model_file, capsys):
    payload = torch.load(model_file, weights_only=True)
    MUTATIONS[name](payload)
    torch.save(payload, tmp_path / "bad.pt")
    assert certify_main([str(tmp_path / "bad.pt")]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1 and err.startswith("pcbf-certify: error: "), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.pt"]


def test_the_hostile_payload_is_live(tmp_path, model_file):
    # The payload above really runs code under an unrestricted unpickle: so its absence is meaningful.
    _bad_inputs(tmp_path, model_file)
    with open(tmp_path / "evil.pkl", "rb") as handle:
        pickle.load(handle).close()
    assert (tmp_path / "MARKER").exists()


def test_refuted_model_in_process(tmp_path, model_file, capsys):
    out_dir = tmp_path / "report"
    code = certify_main([str(model_file), "--out", str(out_dir), *FAST])
    out, err = capsys.readouterr()
    assert code == 1
    cert = json.loads((out_dir / "certificate.json").read_text())
    validate_certificate(cert)
    assert cert["verdict"] == "refuted" and cert["level"] is None and cert["counterexamples"]
    # Independent truth: every counterexample really violates the condition at that point.
    barrier = zero_barrier()
    import numpy as np

    x = np.array([c["x"] for c in cert["counterexamples"]])
    ev = barrier.evaluate(x)
    assert np.all(ev["h_theta"] >= 0) and np.all(ev["c"] < 0)
    assert cert["model"]["sha256"] == __import__("hashlib").sha256(model_file.read_bytes()).hexdigest()
    assert cert["model"]["training"]["final"]["loss"] == pytest.approx(0.05)
    assert out.count("\n") == 1 and out.startswith("pcbf-certify: refuted") and "report in" in out
    assert (out_dir / "figures" / "training.png").is_file() and (out_dir / "figures" / "sets.pdf").is_file()
    assert "Verdict: refuted" in (out_dir / "appendix.md").read_text()


def test_json_via_subprocess_prints_only_the_certificate(tmp_path, model_file):
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""), "CI": "1"}
    run = subprocess.run(
        [sys.executable, "-c", "from pcbf_verify.app.certify_cmd import certify_main; raise SystemExit(certify_main())",
         str(model_file), "--json", "--out", str(tmp_path / "r"), *FAST],
        capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path,
    )
    assert run.returncode == 1, run.stderr
    cert = json.loads(run.stdout)  # the whole of stdout is one JSON document
    validate_certificate(cert)
    assert cert == json.loads((tmp_path / "r" / "certificate.json").read_text())
    assert run.stderr.strip().startswith("pcbf-certify: refuted") and "Traceback" not in run.stderr


def test_subprocess_bad_input_has_no_traceback_or_warning(tmp_path):
    # Out of pytest's capture, warnings would reach stderr: a foreign pickle protocol must still be one line.
    with open(tmp_path / "evil.pkl", "wb") as handle:
        pickle.dump(Evil(tmp_path / "MARKER"), handle, protocol=4)
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    run = subprocess.run(
        [sys.executable, "-c", "from pcbf_verify.app.certify_cmd import certify_main; raise SystemExit(certify_main())",
         str(tmp_path / "evil.pkl")], capture_output=True, text=True, env=env, timeout=120,
    )
    assert run.returncode == 2 and run.stdout == ""
    assert len(run.stderr.splitlines()) == 1 and run.stderr.startswith("pcbf-certify: error: "), run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["evil.pkl"]


@pytest.mark.parametrize("verdict, code", [("certified", 0), ("inconclusive", 3)])
def test_the_command_exits_with_the_certifications_code_and_passes_every_flag(verdict, code, tmp_path, model_file,
                                                                              monkeypatch, capsys):
    """The command returns the exit code of the Certification it gets (the verdict table itself: test_verdict.py)."""
    from tests.helpers import HandCertification

    seen = {}

    def fake_certify(barrier, options, model_info=None, progress=None, checks_used=None):
        seen.update(options=options, model_info=model_info)
        return HandCertification(barrier, verdict, grid_n=10)

    monkeypatch.setattr(certify.run, "certify_barrier", fake_certify)
    monkeypatch.setattr(certify.figures, "make_figures", lambda *a, **k: [])  # figures are tested elsewhere; keep this fast
    argv = [str(model_file), "--out", str(tmp_path / "r"), "--margin", "0.25", "--grid", "7", "--starts", "3",
            "--proof-boxes", "11", "--proof-seconds", "1.5", "--samples", "1300", "--seed", "5", "--accept", "statistical"]
    assert certify_main(argv) == code
    opts = seen["options"]
    assert (opts.margin, opts.grid, opts.starts, opts.proof_max_boxes, opts.proof_max_seconds, opts.statistical_samples,
            opts.seed, opts.accept_statistical) == (0.25, 7, 3, 11, 1.5, 1300, 5, True)
    assert seen["model_info"]["path"] == str(model_file) and len(seen["model_info"]["sha256"]) == 64
    assert capsys.readouterr().out.startswith(f"pcbf-certify: {verdict}")
    # --quiet prints nothing on stdout, and an earlier report folder is replaced.
    assert certify_main([*argv, "--quiet"]) == code
    assert capsys.readouterr() == ("", "")
    assert json.loads((tmp_path / "r" / "certificate.json").read_text())["exit_code"] == code


def test_help_documents_exit_codes(capsys):
    assert certify_main(["--help"]) == 0
    text = capsys.readouterr().out
    for line in ("0  certified", "1  refuted", "2  usage or input error", "3  inconclusive"):
        assert line in text


def test_run_guarded_maps_errors():
    def interrupted():
        raise KeyboardInterrupt

    def bad():
        raise InputError("line one\nline two")

    assert run_guarded("pcbf-train", interrupted) == 130
    assert run_guarded("pcbf-train", bad) == 2
    assert run_guarded("pcbf-train", lambda: 0) == 0


def test_summary_line_for_inconclusive_never_claims_more():
    line = summary_line({"verdict": "inconclusive", "level": None, "counterexamples": [], "coverage": None}, 1.0)
    assert line == "pcbf-certify: inconclusive, 1.0 s"


def test_progress_goes_to_stderr_and_is_off_in_ci(monkeypatch, capsys):
    from pcbf_verify.app.progress import Progress
    from pcbf_verify.terminal import show_progress as progress_enabled

    bar = Progress(True)
    bar("grid", 0.0)
    bar("grid", 1.0)
    bar("proof", 10, 100)
    bar.close()
    out, err = capsys.readouterr()
    assert out == "" and "grid" in err and "proof" in err
    monkeypatch.setenv("CI", "true")
    assert progress_enabled(quiet=False) is False
    monkeypatch.delenv("CI")
    assert progress_enabled(quiet=True) is False


def test_a_bug_is_exit_4_never_a_verdict(tmp_path, model_file, monkeypatch, capsys):
    def broken(*args, **kwargs):
        raise RuntimeError("something inside broke")

    monkeypatch.setattr(certify.run, "certify_barrier", broken)
    assert certify_main([str(model_file), "--out", str(tmp_path / "r")]) == 4
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" in err
    assert err.splitlines()[-1].startswith("pcbf-certify: internal error: RuntimeError: something inside broke")
    assert list(tmp_path.iterdir()) == []


def test_training_events_reach_the_certificate_and_the_appendix(tmp_path):
    """history.collapses (what training noticed about C) is cleaned into model.training.events and a table."""
    events = [
        {"step": 313, "kind": "collapse", "volume_fraction": 0.02, "remedy": "restart 1 of 2 with lr 0.01 -> 0.003",
         "message": "C held 2.0 % of S's samples for 50 steps (below 5 %): restart 1 of 2"},
        {"step": -4, "kind": "collapse", "message": "a negative step is malformed"},
        {"step": 900, "kind": "shrink", "volume_fraction": 7.5, "remedy": None, "message": "x" * 5000},
        "not an event",
    ]
    path = tmp_path / "di.pt"
    save_model(path, zero_barrier(), {"method": "linear", "seed": 0}, {**HISTORY, "collapses": events})
    out_dir = tmp_path / "report"
    assert certify_main([str(path), "--out", str(out_dir), *FAST]) == 1
    cert = json.loads((out_dir / "certificate.json").read_text())
    validate_certificate(cert)
    kept = cert["model"]["training"]["events"]
    assert [e["step"] for e in kept] == [313, 900]
    assert kept[0]["volume_fraction"] == pytest.approx(0.02) and kept[0]["remedy"].startswith("restart 1 of 2")
    assert kept[1]["volume_fraction"] is None and len(kept[1]["message"]) == 400  # out of [0, 1]; bounded text
    appendix = (out_dir / "appendix.md").read_text()
    assert "Training events" in appendix and "restart 1 of 2 with lr 0.01" in appendix
