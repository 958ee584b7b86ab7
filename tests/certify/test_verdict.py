"""The verdict table of DESIGN.md, on the one function that decides it (certify.run.decide_verdict)."""

from __future__ import annotations

import itertools

import pytest

from certify.results import CheckResult, Counterexample
from certify.run import CertifyOptions, decide_verdict

CEX = [Counterexample([0.0, 0.0], 0.5, -1.0, "grid", True)]


def _emptiness(status: str | None, proved_empty: bool = False) -> CheckResult | None:
    if status is None:
        return None
    return CheckResult("emptiness", status, "", 0.0, {"proved_empty": proved_empty})


@pytest.mark.parametrize(
    "cex, proof, stat, emptiness, proved_empty, allow, expected",
    [
        (CEX, True, True, "passed", False, False, ("refuted", None, 1)),  # a re-checked counterexample wins
        ([], True, False, "passed", False, False, ("certified", "sound", 0)),
        ([], True, True, "passed", False, False, ("certified", "sound", 0)),  # sound outranks statistical
        ([], False, True, "passed", False, False, ("certified", "statistical", 0)),
        ([], False, False, "passed", False, False, ("inconclusive", None, 3)),
        ([], True, False, "failed", False, False, ("vacuous", "sound", 5)),  # C not shown non-empty
        ([], True, False, "failed", False, True, ("vacuous", "sound", 0)),  # --allow-vacuous
        ([], False, True, "failed", False, False, ("vacuous", "statistical", 5)),
        ([], False, False, "failed", True, False, ("vacuous", "sound", 5)),  # C proved empty: the claim holds vacuously
        ([], False, False, "failed", False, False, ("inconclusive", None, 3)),
        ([], True, False, "error", False, False, ("inconclusive", None, 3)),  # a check that raised never passes
        ([], True, False, None, False, False, ("inconclusive", None, 3)),
    ],
)
def test_verdict_table(cex, proof, stat, emptiness, proved_empty, allow, expected):
    options = CertifyOptions(allow_vacuous=allow)
    assert decide_verdict(cex, proof, stat, _emptiness(emptiness, proved_empty), options) == expected


def test_exit_codes_are_the_documented_ones():
    """Every combination lands on a documented (verdict, exit code) pair and never exits 0 without a claim."""
    documented = {("certified", 0), ("refuted", 1), ("inconclusive", 3), ("vacuous", 5), ("vacuous", 0)}
    for cex, proof, stat, status, empty, allow in itertools.product(
        ([], CEX), (False, True), (False, True), ("passed", "failed", "error", None), (False, True), (False, True)
    ):
        verdict, level, code = decide_verdict(cex, proof, stat, _emptiness(status, empty), CertifyOptions(allow_vacuous=allow))
        assert (verdict, code) in documented
        if code == 0:
            assert level in ("sound", "statistical") and not cex
            assert verdict == "certified" or allow



def test_the_claim_states_c_inside_s_only_where_it_is_not_by_construction():
    """A polynomial barrier's claim includes C inside S (proved by certify/containment.py); h - MLP^2's does not."""
    from certify.certification import claim_text
    from pcbf_verify.barrier import NeuralBarrier
    from pcbf_verify.polynomial import FeatureMap, PolynomialBarrier
    from pcbf_verify.systems import get_system

    system = get_system("double_integrator")
    assert "C inside S" not in claim_text(NeuralBarrier(system, hidden=(2,)), 0.0)
    # b = 1 - x0^2 - x1^2 in the normalized features
    poly = PolynomialBarrier(system, FeatureMap.for_system(system, (False, False)), [[0, 0], [2, 0], [0, 2]],
                             [1.0, -1.0, -1.0])
    assert claim_text(poly, 0.0).endswith("; and h(x) >= 0 wherever h_theta(x) >= 0 in X (C inside S).")
