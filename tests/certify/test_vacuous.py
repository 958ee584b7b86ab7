"""The verdict ``vacuous`` (exit 5): a claim that holds on an empty C, or on one below --min-volume, never passes a gate.

Issue 10, item 4: a model whose C = {x in X : h_theta(x) >= 0} was empty printed "certified (level sound)"
and exited 0.  C counts as non-empty only with a concrete point re-checked by the barrier's own float64
evaluation, and as empty when interval bounds put h_theta below 0 on all of X.
"""

from __future__ import annotations

import functools
import json
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import torch

from certify.certificate import certificate_errors
from certify.emptiness import emptiness_check
from certify.results import CheckResult
from certify.run import CertifyOptions, Checks, certify_barrier
from pcbf_verify import NeuralBarrier, get_system, save_model
from pcbf_verify.app.certify_cmd import certify_main
from pcbf_verify.barrier import AnalyticBarrier

REPO = Path(__file__).resolve().parents[2]
FAST = dict(grid=100, starts=5, proof_max_seconds=60.0)
CLI_FAST = ["--grid", "100", "--starts", "5", "--proof-seconds", "60", "--no-closed-loop"]


def _di():
    return get_system("double_integrator")


def _empty_analytic() -> AnalyticBarrier:
    """h_theta = -1 - x0^2 < 0 everywhere: C is empty, so the claim holds for no state at all."""
    s = _di()
    return AnalyticBarrier(s, -1 - s.x[0] ** 2, name="empty")


def _lyapunov(shrink: float = 0.0) -> AnalyticBarrier:
    """The double integrator's Lyapunov CBF (valid: c >= |x|^2 on C), its level raised by ``shrink`` times its peak."""
    s = _di()
    A, B, K = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), np.array([[-0.2, -0.6]])
    import scipy.linalg

    P = scipy.linalg.solve_continuous_lyapunov((A + B @ K).T, -np.eye(2))
    P_inv = np.linalg.inv(P)
    rho = min(1.0 / float((K @ P_inv @ K.T)[0, 0]), *(25.0 / P_inv[i, i] for i in range(2)))
    return AnalyticBarrier(s, (1.0 - shrink) * rho - ca.mtimes([s.x.T, ca.DM(P), s.x]), name="lyapunov")


def _constant_network(value: float = 10.0) -> NeuralBarrier:
    """A NeuralBarrier whose MLP outputs ``value`` everywhere: h_theta = h - value^2 < 0 on all of X (h <= 1)."""
    torch.manual_seed(0)
    barrier = NeuralBarrier(_di(), hidden=(8, 8))
    with torch.no_grad():
        barrier.mlp.layers[-1].weight.zero_()
        barrier.mlp.layers[-1].bias.fill_(value)
    return barrier


@pytest.fixture(scope="module")
def empty_model(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("vacuous") / "empty.pt"
    save_model(path, _constant_network(), {"method": "linear", "seed": 0}, {"loss": [1.0, 0.5]})
    return path


# ------------------------------------------------------------------ certify_barrier


def test_empty_analytic_c_is_vacuous_not_certified():
    cert = certify_barrier(_empty_analytic(), CertifyOptions(**FAST))
    assert (cert.verdict, cert.level, cert.exit_code) == ("vacuous", "sound", 5)
    assert cert.check("proof").status == "passed"  # the proof itself is right: the claim holds on the empty set
    d = cert.to_dict()
    assert certificate_errors(d) == []
    e = d["emptiness"]
    assert e["vacuous"] and not e["allowed"] and e["reason"] == "empty" and e["proved_empty"]
    assert e["points_found"] == 0 and not e["nonempty"]
    # The evidence: the largest h_theta any search found (-1 at x0 = 0) and a rigorous upper bound below 0.
    assert e["max_h_theta_found"] == pytest.approx(-1.0, abs=1e-6)
    assert e["h_theta_upper_bound"] is not None and -1.0 - 1e-9 <= e["h_theta_upper_bound"] < 0
    assert e["volume"]["fraction"] == 0.0 and e["volume"]["basis"] == "grid"
    assert e["ipopt"]["starts"] == FAST["starts"]


def test_allow_vacuous_exits_0_and_still_says_vacuous():
    cert = certify_barrier(_empty_analytic(), CertifyOptions(**FAST, allow_vacuous=True))
    assert (cert.verdict, cert.level, cert.exit_code) == ("vacuous", "sound", 0)
    d = cert.to_dict()
    assert d["emptiness"]["allowed"] and certificate_errors(d) == []


def test_empty_neural_c_is_vacuous():
    cert = certify_barrier(_constant_network(), CertifyOptions(**FAST))
    assert (cert.verdict, cert.exit_code) == ("vacuous", 5)
    e = cert.to_dict()["emptiness"]
    assert e["proved_empty"] and e["h_theta_upper_bound"] < -90  # h - 100 <= 1 - 100


def test_a_c_below_min_volume_is_vacuous():
    small = _lyapunov(shrink=0.99)  # the same valid ellipse at 1% of its level: about 0.12% of X
    assert certify_barrier(small, CertifyOptions(**FAST)).verdict == "certified"  # non-empty suffices by default
    cert = certify_barrier(small, CertifyOptions(**FAST, min_volume=0.01))
    assert (cert.verdict, cert.level, cert.exit_code) == ("vacuous", "sound", 5)
    e = cert.to_dict()["emptiness"]
    assert e["reason"] == "below_min_volume" and e["nonempty"] and e["points_found"] > 0
    assert 0 < e["volume"]["fraction"] < 0.01 and e["min_volume"] == 0.01
    assert certificate_errors(cert.to_dict()) == []
    # Every witness is a point of C under the barrier's own evaluation.
    pts = np.array([w["x"] for w in e["witnesses"]])
    assert np.all(small.evaluate(pts)["h_theta"] >= 0)


def test_a_normal_barrier_stays_certified():
    barrier = _lyapunov()
    cert = certify_barrier(barrier, CertifyOptions(**FAST, min_volume=0.05))
    assert (cert.verdict, cert.level, cert.exit_code) == ("certified", "sound", 0)
    e = cert.to_dict()["emptiness"]
    assert e["status"] == "passed" and not e["vacuous"] and e["volume"]["fraction"] > 0.05
    # The grid's area of C, as the coverage reports it, is the volume estimate in 2-D.
    assert e["volume"]["volume"] == pytest.approx(cert.to_dict()["coverage"]["area_C"])


def test_refuted_wins_over_vacuous():
    s = _di()
    cert = certify_barrier(AnalyticBarrier(s, s.h), CertifyOptions(**FAST, min_volume=0.99))
    assert (cert.verdict, cert.exit_code) == ("refuted", 1)
    assert cert.check("emptiness") is None and "emptiness" not in cert.to_dict()


def _undecided(barrier, **kw):
    return {"status": "undecided", "h_theta_upper_bound": None, "boxes_evaluated": 0, "undecided_boxes": 1,
            "undecided_fraction": 1.0, "stopped_by": "max_seconds", "seconds": 0.0, "witness": None}


@pytest.fixture
def passing_prover():
    """Stand-in checks: the proof and edge check pass, and the interval bound of h_theta decides nothing."""
    return Checks(prove=lambda barrier, **kw: CheckResult("proof", "passed", "stand-in", 0.01, {"proved_volume": 0.02}),
                  prove_edge=lambda barrier, **kw: CheckResult("edge", "passed", "stand-in", 0.01),
                  emptiness=functools.partial(emptiness_check, interval_bound=_undecided))


def test_proof_passed_and_no_point_of_c_found_is_vacuous(passing_prover):
    """The issue's Dubins case: the proof passed (proved volume 0.02) but no grid point and no IPOPT solve lies in C."""
    cert = certify_barrier(_empty_analytic(), CertifyOptions(**FAST), checks_used=passing_prover)
    assert (cert.verdict, cert.level, cert.exit_code) == ("vacuous", "sound", 5)
    e = cert.to_dict()["emptiness"]
    assert e["reason"] == "no_point_found" and not e["proved_empty"] and e["interval"]["status"] == "undecided"
    assert certificate_errors(cert.to_dict()) == []


def test_an_emptiness_check_that_raises_is_inconclusive(passing_prover):
    def broken(*args, **kwargs):
        raise RuntimeError("emptiness crashed")

    cert = certify_barrier(_lyapunov(), CertifyOptions(**FAST), checks_used=replace(passing_prover, emptiness=broken))
    assert (cert.verdict, cert.exit_code) == ("inconclusive", 3) and cert.check("emptiness").status == "error"


# ------------------------------------------------------------------ certificate, JUnit, options


def test_schema_ties_vacuous_to_its_evidence():
    d = certify_barrier(_empty_analytic(), CertifyOptions(**FAST)).to_dict()
    assert certificate_errors(d) == []
    bad = json.loads(json.dumps(d))
    bad["exit_code"] = 0  # exit 0 without --allow-vacuous
    assert certificate_errors(bad)
    bad = json.loads(json.dumps(d))
    bad["verdict"], bad["exit_code"] = "certified", 0  # certified although the emptiness check failed
    assert certificate_errors(bad)
    bad = json.loads(json.dumps(d))
    del bad["emptiness"]
    assert certificate_errors(bad)


def test_junit_fails_a_vacuous_verdict_unless_allowed():
    from certify.junit import junit_xml

    for allowed in (False, True):
        d = certify_barrier(_empty_analytic(), CertifyOptions(**FAST, allow_vacuous=allowed)).to_dict()
        root = ET.fromstring(junit_xml(d))
        case = next(c for c in root.iter("testcase") if c.get("name") == "emptiness")
        assert (case.find("failure") is not None) is (not allowed)
        assert (case.find("skipped") is not None) is allowed
        assert int(root.get("failures")) == (0 if allowed else 1)


@pytest.mark.parametrize("value", [-0.1, 1.0, float("nan"), True])
def test_bad_min_volume_is_an_input_error(value):
    from pcbf_verify.errors import InputError

    with pytest.raises(InputError, match="min volume"):
        CertifyOptions(min_volume=value).validate()


# ------------------------------------------------------------------ the command line


def _cert(folder: Path) -> dict:
    return json.loads((folder / "certificate.json").read_text())


def test_cli_empty_neural_model_exits_5(empty_model, tmp_path, capsys):
    code = certify_main([str(empty_model), "--out", str(tmp_path / "r"), *CLI_FAST])
    out = capsys.readouterr().out
    assert code == 5
    assert out.startswith("pcbf-certify: vacuous (level sound)") and "protects nothing" in out
    cert = _cert(tmp_path / "r")
    assert (cert["verdict"], cert["exit_code"]) == ("vacuous", 5) and cert["emptiness"]["proved_empty"]
    assert "Verdict: vacuous" in (tmp_path / "r" / "appendix.md").read_text()
    assert b"<failure" in (tmp_path / "r" / "junit.xml").read_bytes()


def test_cli_allow_vacuous_exits_0(empty_model, tmp_path, capsys):
    code = certify_main([str(empty_model), "--out", str(tmp_path / "r"), *CLI_FAST, "--allow-vacuous"])
    assert code == 0
    assert "exit 0: --allow-vacuous" in capsys.readouterr().out
    cert = _cert(tmp_path / "r")
    assert (cert["verdict"], cert["exit_code"]) == ("vacuous", 0) and cert["emptiness"]["allowed"]


def test_cli_trained_model_stays_certified(tmp_path):
    model = REPO / "reports" / "double_integrator" / "model.pt"
    code = certify_main([str(model), "--out", str(tmp_path / "r"), *CLI_FAST, "--quiet"])
    cert = _cert(tmp_path / "r")
    assert (code, cert["verdict"], cert["level"]) == (0, "certified", "sound")
    assert cert["emptiness"]["status"] == "passed" and cert["emptiness"]["points_found"] > 0


def test_cli_min_volume_above_c_is_vacuous(tmp_path):
    model = REPO / "reports" / "double_integrator" / "model.pt"
    code = certify_main([str(model), "--out", str(tmp_path / "r"), *CLI_FAST, "--quiet", "--min-volume", "0.9"])
    cert = _cert(tmp_path / "r")
    assert (code, cert["verdict"], cert["emptiness"]["reason"]) == (5, "vacuous", "below_min_volume")


@pytest.mark.parametrize("flag", [["--min-volume", "1"], ["--min-volume", "-0.5"], ["--min-volume", "x"]])
def test_cli_bad_min_volume_is_one_line(empty_model, tmp_path, capsys, flag):
    from pcbf_verify.app.certify_cmd import certify_options, certify_parser

    good = certify_options(certify_parser().parse_args([str(empty_model), "--min-volume", "0.5", "--allow-vacuous"]))
    assert (good.min_volume, good.allow_vacuous) == (0.5, True)
    assert certify_main([str(empty_model), "--out", str(tmp_path / "r"), *CLI_FAST, *flag]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.startswith("pcbf-certify: error: ") and "min-volume" in err
    assert "unrecognized" not in err
    assert not (tmp_path / "r").exists()


def test_help_documents_exit_5_and_the_flags(capsys):
    assert certify_main(["--help"]) == 0
    text = capsys.readouterr().out
    assert "5  vacuous" in text and "--min-volume" in text and "--allow-vacuous" in text


def test_a_c_on_the_grid_points_is_not_measured_by_the_grid():
    """Dots of C at every cell centre of the grid: the cell count says all of X, Monte Carlo says almost nothing."""
    from certify.emptiness import emptiness_check
    from certify.grid import grid_check

    s = _di()
    cell = 12.0 / 100  # the grid's cell width on X = [-6, 6]^2 at resolution 100

    def on_centres(x):  # 1 at the cell centres -6 + (i + 1/2) cell, below 1 elsewhere
        return ca.cos(2 * np.pi * (x + 6) / cell - np.pi)

    dots = AnalyticBarrier(s, on_centres(s.x[0]) + on_centres(s.x[1]) - 2 + 1e-6, name="dots")
    grid = grid_check(dots, resolution=100, max_points=100 * 100)
    assert grid.figures["points_in_C"] == 100 * 100  # every grid point lies in C
    check = emptiness_check(dots, [grid], min_volume=0.01, starts=5)
    f = check.figures
    assert f["nonempty"] and f["volume"]["basis"] == "monte_carlo" and f["volume"]["grid_disagrees"]
    assert f["volume"]["fraction"] < 0.01 and (check.status, f["reason"]) == ("failed", "below_min_volume")
