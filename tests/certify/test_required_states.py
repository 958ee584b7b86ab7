"""Required states (ControlAffineSystem.required): C must be shown to contain them, or the verdict is vacuous.

The truth is the double integrator's Lyapunov barrier (tests/certify/test_vacuous.py), whose C is the ellipse
rho - x^T P x >= 0: h_theta = 12.5 at 0, 2.5 at (2, 0), -10 at (3, 0) and -7.5 at (0, 2).
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from certify.certificate import certificate_errors
from certify.junit import junit_element
from certify.required import prove_required
from certify.results import CheckResult
from certify.run import CertifyOptions, decide_verdict
from certify.search import Budget
from pcbf_verify import get_system
from pcbf_verify.app.certify_cmd import summary_line
from pcbf_verify.barrier import AnalyticBarrier
from tests.certify.test_vacuous import FAST, _lyapunov


def _with_required(boxes) -> AnalyticBarrier:
    """The Lyapunov barrier on a double integrator whose required states are ``boxes``."""
    b = _lyapunov()
    system = replace(b.system, required=tuple(boxes))
    return AnalyticBarrier(system, b.expression, name="lyapunov")


INSIDE = ((-1.0, -0.5), (1.0, 0.5))
POINT = ((1.5, 0.0), (1.5, 0.0))  # a box of dimension 0
SEGMENT = ((0.0, 0.0), (2.9, 0.0))  # a box of dimension 1 that leaves C at x0 = 2.5 or so
CROSSING = ((-0.5, -0.5), (0.5, 2.5))


def test_boxes_inside_c_are_proved_and_a_box_that_leaves_it_is_shown_with_a_point():
    passed = prove_required(_with_required([INSIDE, POINT]))
    assert passed.status == "passed" and passed.figures["undecided_boxes"] == 0
    assert [r["status"] for r in passed.figures["boxes"]] == ["proved", "proved"]
    assert all(r["h_theta_lower_bound"] >= 0 for r in passed.figures["boxes"])
    for boxes in ([INSIDE, SEGMENT], [CROSSING]):
        barrier = _with_required(boxes)
        failed = prove_required(barrier)
        assert failed.status == "failed" and not failed.counterexamples  # never a counterexample of the condition
        point = failed.figures["outside_point"]
        assert point["box"] == len(boxes) - 1 and point["h_theta"] < 0
        lo, hi = np.array(boxes[-1])
        assert np.all(np.array(point["x"]) >= lo) and np.all(np.array(point["x"]) <= hi)
        assert barrier.evaluate(np.array([point["x"]]))["h_theta"][0] == pytest.approx(point["h_theta"])


def test_a_box_on_the_edge_of_c_with_a_tiny_budget_is_inconclusive():
    edge = ((-1.8, -0.3), (1.8, 0.3))  # inside C (min h_theta 1.25), but its proof needs more than one box
    result = prove_required(_with_required([edge]), Budget(max_boxes=1, max_seconds=10.0, batch=1))
    assert result.status == "inconclusive" and result.figures["undecided_boxes"] >= 1
    assert prove_required(_with_required([edge])).status == "passed"


def _verdict(required_status):
    emptiness = CheckResult("emptiness", "passed", "", 0.0, {"proved_empty": False})
    required = None if required_status is None else CheckResult("required", required_status, "", 0.0, {})
    return decide_verdict([], True, False, emptiness, CertifyOptions(), required)


def test_the_verdict_needs_the_required_states_shown_inside_c():
    assert _verdict(None) == ("certified", "sound", 0)
    assert _verdict("passed") == ("certified", "sound", 0)
    assert _verdict("failed") == ("vacuous", "sound", 5)
    assert _verdict("inconclusive") == ("vacuous", "sound", 5)
    assert _verdict("error") == ("inconclusive", None, 3)


@pytest.mark.parametrize("boxes, verdict", [([INSIDE, POINT], "certified"), ([INSIDE, SEGMENT], "vacuous")])
def test_certify_barrier_runs_the_check_and_the_certificate_states_it(boxes, verdict):
    from certify.run import certify_barrier

    cert = certify_barrier(_with_required(boxes), CertifyOptions(**FAST))
    assert cert.verdict == verdict and cert.level == "sound"
    d = json.loads(json.dumps(cert.to_dict()))
    assert certificate_errors(d) == []
    assert d["required"]["status"] == ("passed" if verdict == "certified" else "failed")
    cases = {c.get("name"): c for c in junit_element(d).iter("testcase")}
    failed = cases["required"].find("failure") is not None
    assert failed == (verdict == "vacuous")
    if verdict == "vacuous":
        assert "required states" in summary_line(d, 1.0)
        bad = dict(d, verdict="certified", exit_code=0)  # the schema refuses a certificate that hides it
        assert certificate_errors(bad)


def test_a_system_without_required_states_runs_no_required_check():
    from certify.run import certify_barrier

    cert = certify_barrier(_lyapunov(), CertifyOptions(**FAST))
    assert cert.check("required") is None and "required" not in cert.to_dict()


@pytest.mark.parametrize("required, words", [
    ((((0.0, 0.0), (1.0)),), "required must be"),
    ((((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),), "required must be"),
    ((((1.0, 0.0), (0.0, 1.0)),), "required must be"),  # lo > hi
    ((((0.0, float("nan")), (1.0, 1.0)),), "required must be"),
    ((((0.0, 0.0), (7.0, 1.0)),), "leaves the state box"),
    ("abc", "required must be"),
])
def test_malformed_required_states_are_refused(required, words):
    with pytest.raises(ValueError, match=words):
        replace(get_system("double_integrator"), required=required)


def test_required_samples_hold_every_corner_and_stay_in_their_boxes():
    system = replace(get_system("double_integrator"), required=(INSIDE, POINT))
    x = system.sample_required(np.random.default_rng(0), 64)
    assert x.shape == (64, 2)
    first, second = x[:32], x[32:]
    for corner in ([-1.0, -0.5], [1.0, -0.5], [-1.0, 0.5], [1.0, 0.5]):
        assert any(np.allclose(p, corner) for p in first[:4])
    assert np.all((first >= INSIDE[0]) & (first <= INSIDE[1])) and np.allclose(second, [1.5, 0.0])
    assert get_system("double_integrator").sample_required(np.random.default_rng(0), 10).shape == (0, 2)


def test_the_appendix_says_why_a_run_is_vacuous_and_that_the_required_states_were_proved():
    from certify.appendix import render_appendix
    from certify.run import certify_barrier

    for boxes, words in (([INSIDE, POINT], "Required states inside C"), ([INSIDE, SEGMENT], "C is not shown to contain")):
        cert = json.loads(json.dumps(certify_barrier(_with_required(boxes), CertifyOptions(**FAST)).to_dict()))
        markdown, latex = render_appendix(cert, [])
        assert words in markdown and words in latex
