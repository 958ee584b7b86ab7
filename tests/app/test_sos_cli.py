"""pcbf-train --method sos --rounds R and pcbf-certify on the polynomial model file it writes (end to end, in process)."""

from __future__ import annotations

import json

import torch

from pcbf_verify.app import train_cmd
from pcbf_verify.app.certify_cmd import certify_main
from pcbf_verify.checkpoint import load_model
from pcbf_verify.systems import get_system

SYSTEM = "tests.learner.test_sos:unstable_scalar"  # x' = x + u, |u| <= 1, S = [-2, 2]: kernel [-1, 1]
FAST = ["--grid", "400", "--starts", "5", "--proof-seconds", "20"]


def test_sos_loop_then_pcbf_certify(tmp_path, capsys):
    model = tmp_path / "sos.pt"
    code = train_cmd.main([SYSTEM, "--method", "sos", "--degree", "2", "--rounds", "2", "-o", str(model), "--quiet"])
    out = capsys.readouterr().out
    assert code == 0 and "certified (sound)" in out
    training = torch.load(model, weights_only=True)["training"]
    assert training["method"] == "sos" and training["tries"][-1]["certified"] is True
    code = certify_main([str(model), "--system", SYSTEM, "--out", str(tmp_path / "report"), "--quiet", *FAST])
    assert code == 0
    cert = json.loads((tmp_path / "report" / "certificate.json").read_text())
    assert cert["model"]["kind"] == "polynomial" and cert["verdict"] == "certified" and cert["level"] == "sound"
    assert {c["name"]: c["status"] for c in cert["checks"]}["containment"] == "passed"


def test_pcbf_certify_refuses_a_hostile_polynomial_file_in_one_line(tmp_path, capsys):
    model = tmp_path / "sos.pt"
    assert train_cmd.main([SYSTEM, "--method", "sos", "--degree", "2", "-o", str(model), "--quiet"]) == 0
    payload = torch.load(model, weights_only=True)
    payload["polynomial"]["coefficients"][0] = float("inf")
    torch.save(payload, tmp_path / "bad.pt")
    capsys.readouterr()
    assert certify_main([str(tmp_path / "bad.pt"), "--system", SYSTEM, "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "non-finite" in err[0]
    assert not (tmp_path / "r").exists()


def test_sos_iterations_bound_the_alternation(tmp_path):
    """--sos-iterations N stops the alternation after N rounds (0: the LQR start alone), and the file records it."""
    for rounds in (0, 1):
        model = tmp_path / f"sos{rounds}.pt"
        code = train_cmd.main([SYSTEM, "--method", "sos", "--degree", "2", "--sos-iterations", str(rounds),
                               "-o", str(model), "--quiet"])
        assert code == 0
        training = load_model(model, system=get_system(SYSTEM)).training
        assert training["iterations"] == rounds and training["sos"]["rounds"] == rounds


def test_the_loops_proof_budget_comes_from_the_command_line(tmp_path, capsys):
    """--proof-boxes sets each round's proof budget: one box cannot decide the scalar's proof, the default can."""
    model = tmp_path / "tight.pt"
    code = train_cmd.main([SYSTEM, "--method", "sos", "--degree", "2", "--rounds", "1", "--proof-boxes", "1",
                           "-o", str(model), "--quiet"])
    assert code == 1 and "certified" not in capsys.readouterr().out.replace("not certified", "")
    tries = load_model(model, system=get_system(SYSTEM)).training["tries"]
    assert [t["proof"] for t in tries] == ["inconclusive"]
    # Without --rounds there is no loop to budget: one line, exit 2.
    assert train_cmd.main([SYSTEM, "--method", "sos", "--proof-seconds", "5", "-o", str(model)]) == 2
    assert "add --rounds N" in capsys.readouterr().err


def test_the_loops_edge_proof_has_the_proofs_budget():
    """round_checks gives the edge proof the loop's proof budget, as pcbf-certify does (the planar quadrotor's
    edge needs 233 954 boxes, past the edge's own default of 200 000)."""
    from certify.results import CheckResult
    from certify.run import Checks
    from pcbf_verify.app.loop import LoopConfig, round_checks

    seen = {}

    def passed(name):
        return CheckResult(name, "passed", "stand-in", 0.0)

    def prove_edge(barrier, **budget):
        seen.update(budget)
        return passed("edge")

    run = Checks(grid=lambda barrier, **kw: passed("grid"), nlp=lambda barrier, **kw: passed("nlp"),
                 prove=lambda barrier, **kw: passed("proof"), prove_edge=prove_edge)
    loop = LoopConfig(proof_max_boxes=12_345_678, proof_max_seconds=456.0)
    *_, edge, found = round_checks(object(), loop, seed=0, run=run)
    assert edge.status == "passed" and not found
    assert seen == {"max_boxes": 12_345_678, "max_seconds": 456.0}


def test_the_sos_loop_proves_with_pcbf_certifys_budget_unless_told(tmp_path, monkeypatch):
    """--method sos checks each try with pcbf-certify's proof budget (a 6-D polynomial barrier takes millions of
    boxes, past the neural loop's 100 000 a round); --proof-boxes and --proof-seconds still set it."""
    from certify.certification import CertifyOptions
    from pcbf_verify.app.loop import LoopConfig

    seen = []

    class Stop(Exception):
        pass

    def fake_run_sos(system, config, output, loop=None, **kw):
        seen.append((loop.proof_max_boxes, loop.proof_max_seconds))
        raise Stop

    monkeypatch.setattr(train_cmd, "run_sos", fake_run_sos)
    base = [SYSTEM, "--method", "sos", "--degree", "2", "--rounds", "1", "-o", str(tmp_path / "m.pt"), "--quiet"]
    for extra in ([], ["--proof-boxes", "777"], ["--proof-seconds", "12"]):
        try:
            train_cmd.main(base + extra)
        except Stop:
            pass
    defaults = CertifyOptions()
    assert seen == [(defaults.proof_max_boxes, defaults.proof_max_seconds), (777, defaults.proof_max_seconds),
                    (defaults.proof_max_boxes, 12.0)]
    assert defaults.proof_max_boxes > LoopConfig().proof_max_boxes


def test_the_sos_loop_certifies_only_with_the_required_states_proved(tmp_path, capsys):
    """A required box inside the kernel: certified, the check passed; one outside it ([1.5, 1.6], reachable by no
    invariant set): not certified (exit 1), whatever the condition's proof says, as in the neural loop."""
    held = tmp_path / "held.pt"
    assert train_cmd.main(["tests.learner.test_sos:unstable_scalar_required", "--method", "sos", "--degree", "2",
                           "--rounds", "1", "-o", str(held)]) == 0
    assert "required states passed" in capsys.readouterr().out
    assert torch.load(held, weights_only=True)["training"]["tries"][-1]["required"] == "passed"
    out = tmp_path / "out.pt"
    code = train_cmd.main(["tests.learner.test_sos:unstable_scalar_required", "--param", "lo=1.5", "--param", "hi=1.6",
                           "--method", "sos", "--degree", "2", "--rounds", "1", "-o", str(out)])
    assert code == 1
    tries = torch.load(out, weights_only=True)["training"]["tries"]
    assert not tries[-1]["certified"] and tries[-1]["required"] in ("failed", "not run")
