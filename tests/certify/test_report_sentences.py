"""Every sentence of the appendix that states a result is computed from the numbers of the certificate it renders.

Each test renders a hand-built certificate whose numbers contradict a sentence the appendix used to write
as fixed text (e.g. "the predictive filter keeps the sampled states in S" beside a table in which 2 of 3
predictive runs left S) and checks that the text now says what the numbers say.
"""

from __future__ import annotations

import copy

import pytest

from certify.appendix import render_appendix
from certify.certificate import validate_certificate

# The notes and references an earlier closed_loop_study wrote into certificates, with their fixed claims.
OLD_NOTES = [
    "cbf_qp: sampled-data CBF-QP for dt = 0.02 s, hold factor 2, exact projection onto the tightened input set "
    "(one input); it keeps C over the hold wherever the tightened constraint can be met.",
    "predictive: MPC, horizon 10, dt 0.05 s, terminal set C, on the first 3 initial states; it keeps the sampled "
    "states in S, not C (0 of 150 solves fell back to the CBF-QP).",
]
OLD_REFERENCES = {"push-out": "the vertex of U that lowers h fastest (leaves S without a filter)"}


def _check(name, status, summary="", figures=None):
    return {"name": name, "status": status, "summary": summary, "seconds": 0.1, "figures": figures or {},
            "counterexamples": []}


def _row(filt, ref, n, left_c, left_s, min_h_theta, dt=0.02):
    return {"filter": filt, "reference": ref, "trajectories": n, "dt": dt, "left_C": left_c, "left_S": left_s,
            "min_h_theta": min_h_theta, "mean_deviation": 0.5, "mean_step_ms": 0.2, "tolerance_C": 1e-5,
            "integration_error": 1e-9, "steps_infeasible_in_C": 0 if filt != "unfiltered" else None, "observe": 4}


def base_certificate() -> dict:
    """A schema-valid certificate of a sound verdict on a 2-D system with an analytic kernel and a closed loop."""
    cert = {
        "schema": "pcbf-verify-certificate", "schema_version": 1, "verdict": "certified", "level": "sound",
        "exit_code": 0,
        "claim": {"text": "For every state x in X with h_theta(x) >= 0: c(x) >= 0.", "margin": 0.0, "level_set": 0.0,
                  "alpha": {"kind": "linear", "gamma": 1.0}, "condition": "c(x) >= m",
                  "domain": {"state_lo": [-3.0, -1.0], "state_hi": [3.0, 1.0], "periodic": [False, False]}},
        "model": {"path": "model.pt", "sha256": "0" * 64, "kind": "neural", "architecture": {"hidden": [8]}},
        "system": {"ref": "inverted_pendulum", "name": "inverted_pendulum", "params": {}, "fingerprint": "f" * 64,
                   "state_names": ["theta", "omega"], "input_names": ["u"], "vertices": [[-1.0], [1.0]],
                   "safe_set": "|theta| <= pi/3", "kernel_description": "braking curve, mirrored"},
        "checks": [
            _check("grid", "passed", "no violation", {"points": 1000, "violations": 0, "area_C": 3.2}),
            _check("nlp", "passed", "no counterexample from 100 starts"),
            _check("proof", "passed", "proved on C",
                   {"proved_boxes": 5721, "proved_volume": 3.312, "outside_boxes": 1966, "undecided_boxes": 0,
                    "undecided_volume": 0.0, "c_lower_bound": 4.92e-08}),
            _check("edge", "passed", "h_theta < 0 on all 4 faces", {"h_theta_upper_bound": -1.2e-10}),
        ],
        "counterexamples": [],
        "coverage": {"area_C": 3.2, "area_S": 4.2, "kernel_area": 3.27, "coverage": 0.9846, "leak": 0.0},
        "statistical": None,
        "timings": {"total": 5.0},
        "seeds": {"seed": 0},
        "versions": {"pcbf_verify": "0.1.0", "python": "3.12", "numpy": "2", "torch": "2", "casadi": "3"},
        "created": "2026-12-13T10:59:05Z",
        "closed_loop": {
            "trajectories": 8, "seed": 0, "t_final": 5.0, "references": dict(OLD_REFERENCES),
            "rows": [_row("cbf_qp", "push-out", 8, 0.0, 0.0, 0.0013),
                     _row("unfiltered", "push-out", 8, 1.0, 1.0, -18.8),
                     _row("predictive", "push-out", 3, 1.0, 2 / 3, -0.11, dt=0.05)],
            "passed": True, "notes": list(OLD_NOTES), "seconds": 12.0,
        },
    }
    validate_certificate(cert)
    return cert


def render(cert: dict, figures=()) -> tuple[str, str]:
    validate_certificate(cert)
    return render_appendix(cert, list(figures))


def section(md: str, title: str) -> str:
    return md.split(f"## {title}")[1].split("\n## ")[0]


def lead(md: str) -> str:
    """The verdict paragraph (the result in one sentence) and the evidence paragraph after it."""
    return "\n\n".join(md.split("\n\n")[1:3])


def run_cells(loop: str, run: str) -> dict[str, str]:
    """Return {column: cell} of one run's row of the closed-loop table in the Markdown section."""
    lines = [line for line in loop.splitlines() if line.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    row = next(line for line in lines[2:] if line.strip("|").split("|")[0].strip() == run)
    return dict(zip(head, (c.strip() for c in row.strip("|").split("|"))))


def test_predictive_runs_that_left_S_are_counted_and_nothing_keeps():
    md, tex = render(base_certificate())
    loop = section(md, "Closed loop under safety filters")
    # The table holds the predictive row with left_S = 2/3 of 3 trajectories: its cells count them.
    cells = run_cells(loop, "predictive/push-out")
    assert cells["left C"] == "3/3" and cells["left S"] == "2/3"
    assert "keeps" not in md and "keeps" not in tex
    # The setting stays, and the solve count of the old note is kept beside it.
    assert "terminal set C, on the first 3 initial states (0 of 150 solves fell back to the CBF-QP)" in loop


def test_desired_input_says_what_the_unfiltered_row_shows():
    cert = base_certificate()
    cert["closed_loop"]["rows"][1].update(left_S=0.0, left_C=0.25)  # unfiltered push-out: nobody left S
    md, _ = render(cert)
    loop = section(md, "Closed loop under safety filters")
    assert "leaves S without a filter" not in loop
    assert "push-out: the vertex of U that lowers h fastest (without a filter 0 of 8 trajectories left S)" in loop
    cells = run_cells(loop, "unfiltered/push-out")
    assert cells["left C"] == "2/8" and cells["left S"] == "0/8"


def test_cbf_qp_line_counts_the_rows_and_flags_a_contradiction():
    cert = base_certificate()
    cert["closed_loop"]["rows"][0]["left_C"] = 0.125  # 1 of 8 CBF-QP trajectories left C ...
    md, _ = render(cert)  # ... while "passed" still says true
    loop = section(md, "Closed loop under safety filters")
    assert "No CBF-QP trajectory left C" not in loop
    assert "**1 of 8 CBF-QP trajectories left C beyond the tolerance**" in loop and "push-out: 1 of 8" in loop
    assert "closed\\_loop.passed is true, which its own rows contradict" in loop
    cert["closed_loop"]["rows"][0]["left_C"] = 0.0
    md, _ = render(cert)
    assert "**No CBF-QP trajectory left C.** (0 of 8 trajectories over 1 desired input(s).)" in md
    assert "contradict" not in md


def test_sound_verdict_states_the_proof_numbers_and_refuses_an_unbacked_level():
    md, tex = render(base_certificate())
    assert md.split("\n\n")[1].startswith("**Verdict: certified (level: sound).** Interval branch-and-bound proved")
    first = lead(md)
    assert "5721 box(es) proved (volume 3.312), 1966 outside C, 0 undecided" in first
    assert "**passed**" in first and "Both passed, so the claim below holds on all of C." in first
    assert "C covers 98.46 % of the analytic viability kernel (leak 0)" in md.split("\n\n")[1]
    cert = base_certificate()
    cert["checks"][3]["status"] = "inconclusive"  # the edge rule was not shown
    md, _ = render(cert)
    first = lead(md)
    assert "proved" not in md.split("\n\n")[1] and "holds on all of C" not in first
    assert "do not both show passed: this certificate does not carry its level" in md.split("\n\n")[1]
    del cert["checks"][3]
    md, _ = render(cert)
    assert "The certificate records no edge check." in lead(md)


def test_inconclusive_verdict_names_the_undecided_boxes_and_the_flagged_points():
    cert = base_certificate()
    cert.update(verdict="inconclusive", level=None, exit_code=3)
    cert["checks"][0]["figures"]["violations"] = 12
    cert["checks"][2].update(status="inconclusive", figures={"proved_boxes": 900, "outside_boxes": 40,
                                                             "undecided_boxes": 7, "undecided_volume": 0.02})
    del cert["checks"][3]
    cert.pop("closed_loop")
    md, _ = render(cert)
    first = lead(md)
    assert "Nothing was refuted and nothing was proved" not in first
    assert "Counterexamples confirmed: 0. The grid flagged 12 point(s) that the re-check did not confirm." in \
        md.split("\n\n")[1]
    assert "**inconclusive**: 900 box(es) proved, 40 outside C, 7 undecided (volume 0.02)" in first
    assert "certified" not in md.replace("not certified", "")
    cex = section(md, "Counterexamples")
    assert "None of the checks found a counterexample" not in cex
    assert "No counterexample: the 3 check(s) that ran (grid, nlp, proof) confirmed none." in cex
    assert "The grid flagged 12 point(s) that the re-check did not confirm." in cex


def test_refuted_without_a_rechecked_point_does_not_call_the_claim_false():
    cert = base_certificate()
    cert.update(verdict="refuted", level=None, exit_code=1)
    cert.pop("closed_loop")
    cert["counterexamples"] = [{"x": [0.1, 0.2], "h_theta": 0.3, "c": -0.5, "source": "grid", "rechecked": False}]
    md, _ = render(cert)
    first = md.split("\n\n")[1]
    assert "claim is false" not in first.lower()
    assert "0 of them re-checked" in first and "none is re-checked" in first and "(smallest c = -0.5)" in first
    cert["counterexamples"][0]["rechecked"] = True
    first = render(cert)[0].split("\n\n")[1]
    assert "1 of them re-checked" in first and ": the claim is false." in first


def test_statistical_verdict_counts_the_confirmed_counterexamples():
    cert = base_certificate()
    cert.update(level="statistical", statistical={"samples": 100000, "beta": 1e-6, "violation_bound": 1.38e-4})
    cert["counterexamples"] = [{"x": [0.1, 0.2], "h_theta": 0.3, "c": -0.5, "source": "nlp", "rechecked": True}]
    md, _ = render(cert)
    first = md.split("\n\n")[1]
    assert "No counterexample was found" not in first
    assert "The checks confirmed 1 counterexample(s), and the statistical check drew 100000 i.i.d. samples" in first


def test_coverage_sentence_carries_the_numbers_and_the_leak():
    cert = base_certificate()
    cert["coverage"].update(coverage=0.9, leak=0.25)
    md, tex = render(cert)
    cov = section(md, "Coverage of the viability kernel")
    assert "C covers 90 % of K" in cov and "a volume 0.25 of C lies outside K" in cov
    assert "the analytic viability kernel" in cov and "K is the system's closed form: braking curve, mirrored." in cov
    cert["coverage"]["leak"] = 0.0
    cov = section(render(cert)[0], "Coverage of the viability kernel")
    assert "no grid point of C lies outside K (leak 0)" in cov and "lies outside K," not in cov


def test_coverage_against_an_hj_kernel_states_its_source():
    cert = base_certificate()
    cert["coverage"].update(coverage=0.95, leak=0.01, ground_truth={
        "source": "hj", "grid": [121, 121], "time_horizon": 50.0, "backward_time": 6.0, "converged": False,
        "last_change": 3e-3, "tolerance": 1e-4, "target": "safe_set", "accuracy": "very_high",
        "cache_key": "abc123", "from_cache": True, "area": 3.3, "hj_reachability": "0.7.0"})
    md, tex = render(cert, ["sets"])
    cov = section(md, "Coverage of the viability kernel")
    assert "Against K, the HJ viability kernel (121x121 grid)" in cov and "C covers 95 % of K" in cov
    assert "as far as the HJ grid resolves K" in cov
    assert "did NOT converge after 6 s of backward time (horizon 50 s" in cov and "`abc123`" in cov
    assert "(read from the cache)" in cov and "did not converge is larger than the true one" in cov
    caption = md.split("*Figure (sets):*")[1].split("\n")[0]
    assert "the HJ viability kernel (121x121 grid) (dotted)" in caption and "analytic" not in caption
    assert "abc123" in tex


def test_no_kernel_is_said_with_its_reason_and_drawn_nowhere():
    cert = base_certificate()
    cert["coverage"].update(kernel_area=None, coverage=None, leak=None, ground_truth={"source": "none"})
    md, _ = render(cert, ["sets"])
    cov = section(md, "Coverage of the viability kernel")
    assert "No ground truth for the viability kernel was used in this run (--kernel none" in cov
    assert "viability kernel" not in md.split("*Figure (sets):*")[1].split("\n")[0]
    cert["system"]["kernel_description"] = None
    md, _ = render(cert, ["sets", "closed_loop"])
    assert "--kernel hj computes one" in section(md, "Coverage of the viability kernel")
    assert "viability kernel" not in md.split("*Figure (closed\\_loop):*")[1].split("\n")[0]


@pytest.mark.parametrize("key", ["left_C", "left_S"])
def test_each_run_sentence_follows_its_own_row(key):
    cert = base_certificate()
    rows = copy.deepcopy(cert["closed_loop"]["rows"])
    rows[2][key] = 0.0
    cert["closed_loop"]["rows"] = rows
    md, _ = render(cert)
    cells = run_cells(section(md, "Closed loop under safety filters"), "predictive/push-out")
    expected = ("0/3", "2/3") if key == "left_C" else ("3/3", "0/3")
    assert (cells["left C"], cells["left S"]) == expected


def test_statistical_verdict_states_the_boundary_sample_beside_the_first():
    """The second sample on dC (certify.statistical, key ``boundary``) gets its own sentence, in both formats."""
    cert = base_certificate()
    near = {"samples": 1000, "beta": 1e-6, "violation_bound": 0.0138, "bisection_steps": 32,
            "distribution": "D_B: points on dC, ... keeping the end with h_theta >= 0", "statement": "..."}
    cert.update(level="statistical", statistical={"samples": 10000, "beta": 1e-6, "violation_bound": 1.38e-3,
                                                  "boundary": near})
    md, tex = render(cert)
    assert "A second, independent sample of 1000 points on the boundary of C" in md
    assert "keeping the end with h_theta >= 0" in md and "union bound" in md
    assert "union bound" in tex
