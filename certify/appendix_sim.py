"""Appendix sections beside the verdict: the robust claim, the closed loop under safety filters, the learn-verify loop.

None of them changes the verdict; each sentence is counted from the rows of the certificate it renders.
"""

from __future__ import annotations

import math
import re
from typing import Any

from certify.appendix_captions import figure_caption
from certify.loop_record import events_record, growth_rows, loop_held_index, loop_record
from certify.render import H_THETA, B, C, Doc, M, N, Seg, T, prose, value_cell, vector_text

MAX_COUNTEREXAMPLE_ROWS = 10  # rows shown in a table; certificate.json keeps all of them


def counterexample_table(doc: Doc, cert: dict, cex: list[dict]) -> None:
    """A compact table of counterexamples: the first MAX_COUNTEREXAMPLE_ROWS, the rest in certificate.json."""
    names = cert["system"]["state_names"]
    shown = cex[:MAX_COUNTEREXAMPLE_ROWS]
    doc.table(["#", f"x = ({', '.join(names)})", [H_THETA], "c", "source", "re-checked"],
              [[str(i + 1), [C(vector_text(c["x"]))], [N(c.get("h_theta"))], [N(c.get("c"))], str(c.get("source", "")),
                "yes" if c.get("rechecked") else "no"] for i, c in enumerate(shown)],
              "rp{0.42\\linewidth}rrll", size="small")
    if len(cex) > len(shown):
        doc.para(T(f"The first {len(shown)} of {len(cex)} are listed; all are in certificate.json."))


def robust_block(doc: Doc, cert: dict) -> None:
    """The robust claim (--disturbance): its own status line; the nominal verdict above is not affected (its figure
    is among the figures)."""
    robust = cert.get("robust")
    if not robust:
        return
    doc.subsection("Robust claim under a bounded disturbance")
    words = {"passed": "proved (interval branch-and-bound, rounding accounted for)", "failed": "refuted",
             "inconclusive": "inconclusive (not decided within the budget)", "skipped": "not checked",
             "error": "not decided (a sub-check raised)"}
    parts = []
    for part in ("proof", "edge"):
        sub = (robust.get("figures") or {}).get(part)
        if isinstance(sub, dict):
            parts.append(f"{part} {sub.get('status', '?')}")
    doc.para(B(f"Robust claim: {words.get(robust['status'], robust['status'])}."),
             T(" This status is separate from the verdict above, which speaks of C only. "),
             T("Disturbance bound D = "), N(robust["disturbance"]), T(", γ = "), N(robust["gamma"]),
             T(", inflated level −D/γ = "), N(robust["level"]), T(f" ({', '.join(parts)})." if parts else "."))
    doc.para(*prose(robust["claim"]))
    doc.para(T("Why margin 0 on the inflated set: with ẋ = f + g u + d and |∇"), H_THETA, T(" · d| ≤ D, a filter that "
               "enforces the condition gives dh/dt ≥ −γ h − D, so {"), H_THETA, T(" ≥ −D/γ} is invariant provided the "
               "constraint is feasible there, i.e. c ≥ 0 on that set. c ≥ −D would only give a nominal dh/dt ≥ 0 on its "
               "edge, which the disturbance can push below 0."))
    doc.para(*prose(robust.get("summary", "")))
    cex = robust.get("counterexamples") or []
    doc.para(T(f"Counterexamples on the inflated set: {len(cex)}."))
    if cex:
        counterexample_table(doc, cert, cex)


CLOSED_LOOP_COLUMNS = (
    ("run", [T("filter / "), M(r"$u_{\mathrm{des}}$", r"$u_{\mathrm{des}}$")]), ("trajectories", "N"), ("dt", "dt [s]"), ("left_C", "left C"),
    ("left_S", "left S"), ("min_h_theta", [T("min "), H_THETA]), ("mean_deviation", "dev"), ("mean_step_ms", "ms"),
    ("tolerance_C", "tol"), ("steps_infeasible_in_C", "inf. in C"),
)


def _kappa_text(loop: dict) -> str:
    """Return the hold factor of the CBF-QP rows as text (or 'see certificate.json')."""
    kappas = {row.get("hold_factor") for row in loop.get("rows", []) if row.get("filter") == "cbf_qp"}
    kappas.discard(None)
    return ", ".join(f"{k:g}" for k in sorted(kappas)) or "see certificate.json"


def _observe_text(loop: dict) -> str:
    """Return the number of observed sub-intervals per hold, as text."""
    obs = {row.get("observe") for row in loop.get("rows", [])}
    obs.discard(None)
    return ", ".join(f"{o - 1} interior" for o in sorted(obs)) or "the sampling"


# Fixed claims that certificates written before the sentences were derived carried in their closed-loop notes and
# references ("it keeps the sampled states in S" beside a table of runs that left S): the renderer drops them and
# says instead what the rows show.
_FIXED_CLAIMS = (re.compile(r";\s*it keeps [^(]*?(?=\s*\(|\.?$)"), re.compile(r"\s*\(leaves S without a filter\)"))


def _without_fixed_claims(text: str) -> str:
    """Return a note or reference text with the fixed claims of older certificates removed (settings stay)."""
    for pattern in _FIXED_CLAIMS:
        text = pattern.sub("", text)
    return text


def _count(fraction: Any, total: Any) -> int | None:
    """Return how many of ``total`` runs a recorded fraction stands for, or None when either is not a number."""
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not math.isfinite(fraction):
        return None
    if isinstance(total, bool) or not isinstance(total, int):
        return None
    return int(round(float(fraction) * total))


def _unfiltered_words(rows: list[dict], reference: str) -> str:
    """Return ' (without a filter k of N trajectories left S)' from the unfiltered row of that desired input."""
    row = next((r for r in rows if r.get("filter") == "unfiltered" and r.get("reference") == reference), None)
    if row is None:
        return ""
    left = _count(row.get("left_S"), row.get("trajectories"))
    return "" if left is None else f" (without a filter {left} of {row['trajectories']} trajectories left S)"


def _cbf_qp_paragraph(doc: Doc, loop: dict, rows: list[dict]) -> None:
    """Whether CBF-QP trajectories left C, counted from the CBF-QP rows (and checked against ``passed``)."""
    qp = [r for r in rows if r.get("filter") == "cbf_qp"]
    counts = [(_count(r.get("left_C"), r.get("trajectories")), r.get("trajectories")) for r in qp]
    left = sum(k for k, _ in counts if k is not None)
    total = sum(n for _, n in counts if isinstance(n, int))
    if not qp:
        doc.para(T("No CBF-QP run is recorded."))
    elif left == 0:
        doc.para(B("No CBF-QP trajectory left C."),
                 T(f" (0 of {total} trajectories over {len(qp)} desired input(s).)"))
    else:
        where = ", ".join(f"{r.get('reference')}: {k} of {n}" for r, (k, n) in zip(qp, counts) if k)
        doc.para(B(f"{left} of {total} CBF-QP trajectories left C beyond the tolerance"),
                 T(f" ({where}): the sampled-data margin (an estimate) was too small for this control period, or the "
                   "certificate and the simulation disagree; rerun with a shorter period or a larger hold factor, and "
                   "report it if that does not help."))
    passed = loop.get("passed")
    if qp and isinstance(passed, bool) and passed != (left == 0):
        doc.para(B(f"The certificate's closed_loop.passed is {str(passed).lower()}, which its own rows contradict."))


def _fraction_cell(fraction: Any, total: Any) -> list[Seg]:
    """'k/N': how many of the row's trajectories a recorded fraction stands for."""
    k = _count(fraction, total)
    return [T("n/a")] if k is None else [N(k), T(f"/{total}")]


def _closed_loop_cell(key: str, row: dict) -> list[Seg]:
    if key == "run":
        return [T(f"{row.get('filter')}/{row.get('reference')}")]
    if key in ("left_C", "left_S"):
        return _fraction_cell(row.get(key), row.get("trajectories"))
    if key == "fallbacks":
        solves, fallbacks = row.get("solves"), row.get("fallbacks")
        ok = all(isinstance(v, int) and not isinstance(v, bool) for v in (solves, fallbacks))
        return [N(fallbacks), T(f"/{solves}")] if ok else [T("")]
    return value_cell(row.get(key))


U_DES = M(r"$u_{\mathrm{des}}$", r"$u_{\mathrm{des}}$")
SAMPLED = (r"$c_u(x_k) + \kappa\, \Delta t\, \dot c_u(x_k) \geq 0$", r"$c_u(x_k) + \kappa\, \Delta t\, \dot c_u(x_k) \geq 0$")


def _closed_loop_intro(doc: Doc, loop: dict, rows: list[dict]) -> None:
    refs = loop.get("references") or {}
    doc.para(T(f"Simulation evidence, not part of the certified claim: {loop['trajectories']} initial states drawn "
               f"uniformly in C (seed {loop['seed']}), fixed-step RK4 with zero-order hold. Desired inputs "), U_DES,
             T(": " + ("; ".join(f"{k}: {_without_fixed_claims(str(v))}{_unfiltered_words(rows, k)}"
                                 for k, v in refs.items()) or "see certificate.json")),
             T(". The CBF-QP is the sampled-data filter: it also enforces "), M(*SAMPLED), T(" (κ = "),
             T(_kappa_text(loop)),
             T("), so that the condition holds over the hold where the rate of "), M("$c_u$", "$c_u$"),
             T(" stays above κ times its value at the sample; the rate is measured at the sample only, so this is an "
               "estimate, not a proof. The state is observed at "), T(_observe_text(loop)),
             T(" points per hold; a trajectory leaves C (S) when "), H_THETA,
             T(" (h) drops below minus the tolerance tol (RK4 error estimate plus chord error between observed points; "
               "docs/filters.md)."))


def _flight_paragraph(doc: Doc, loop: dict) -> None:
    """The obstacle flight of the slides (pcbf_verify.filters.flight): where it starts and ends, what it hit."""
    fl = loop["flight"]
    region, goal, obstacle = fl.get("start_region") or {}, fl.get("goal"), fl.get("obstacle") or {}
    doc.para(T("The obstacle flight of the source: the initial states hover (zero velocities, angles and rates) at "
               f"positions uniform in the box {vector_text(region.get('lo', []))} to {vector_text(region.get('hi', []))} "
               f"that lie in C; the desired input is the {fl.get('controller', 'nominal controller')} towards the goal "
               f"{vector_text(goal or [])}, blind to the obstacle x in {vector_text(obstacle.get('x', []))}, "
               f"y in {vector_text(obstacle.get('y', []))}."))
    outcome = fl.get("outcome") or {}
    for name, label in (("cbf_qp", "Under the CBF-QP"), ("unfiltered", "Unfiltered")):
        o = outcome.get(name)
        if not isinstance(o, dict):
            continue
        d = o.get("min_distance")
        distance = f"{d:.3g} m" if isinstance(d, (int, float)) and math.isfinite(d) else "not recorded"
        doc.para(T(f"{label}: {o.get('collisions')} of {loop.get('trajectories')} paths reach the obstacle "
                   f"(smallest distance {distance}), {o.get('exits_from_C')} leave C, "
                   f"{o.get('reached_goal')} end within {fl.get('goal_radius', 0.1):g} m of the goal."))


def closed_loop_block(doc: Doc, cert: dict, figure_names: list[str]) -> None:
    """The closed-loop study: per-filter table and figure; simulation evidence, not part of the claim."""
    loop = cert.get("closed_loop")
    if not loop:
        return
    doc.subsection("Closed loop under safety filters")
    rows = [r for r in loop.get("rows", []) if isinstance(r, dict)]
    _closed_loop_intro(doc, loop, rows)
    if isinstance(loop.get("flight"), dict):
        _flight_paragraph(doc, loop)
    _cbf_qp_paragraph(doc, loop, rows)
    columns = list(CLOSED_LOOP_COLUMNS)
    if any("solves" in r for r in rows):
        columns.append(("fallbacks", "fallb."))
    doc.table([label for _, label in columns], [[_closed_loop_cell(key, row) for key, _ in columns] for row in rows],
              "l" + "r" * (len(columns) - 1), size="footnotesize")
    notes = [_without_fixed_claims(str(n)) for n in loop.get("notes") or []]
    doc.para(T("Columns: N trajectories, control period dt, trajectories that left C and S (counted from the recorded "
               "fractions), the smallest "), H_THETA, T(" met, dev = mean |u − "), U_DES,
             T("|, ms = mean time per step, tol = the largest tolerance used for C (its RK4 part, "
               "the integration error, is in certificate.json), inf. in C = control steps in C where no input met the sampled-data constraint (the best input "
               "was applied)" + (", fallb. = solves that fell back to the CBF-QP" if len(columns) > len(CLOSED_LOOP_COLUMNS)
                                 else "") + "."),
             T(" Settings: " + " ".join(notes) if notes else ""))
    if "closed_loop" in figure_names:
        doc.figures([("closed_loop", figure_caption("closed_loop", cert))], width="\\linewidth",
                    height="0.5\\textheight")


def _loop_intro(doc: Doc, loop: dict) -> None:
    rounds = loop["rounds"]
    margin = loop.get("margin")
    kinds = list(dict.fromkeys(r["kind"] for r in rounds if r["kind"] != "round"))
    checks = sum(r["kind"] != "round" for r in rounds)
    shown = ", ".join(kinds[:3]) + (f" and {len(kinds) - 3} more kinds" if len(kinds) > 3 else "")
    also = f" and {checks} further check(s) ({shown})" if checks else ""
    doc.para(T(f"The model file records {len(rounds) - checks} round(s){also} of the learn–verify loop of "
               "pcbf-train --rounds, each checked with the loop's fast checks (a coarse grid, a few IPOPT starts and, "
               "when they found nothing, short interval proofs of the condition and the edge rule"),
             T("" if margin is None else f" at margin {margin:g}"),
             T("); counterexamples joined the training set before the next fine-tune, and a round is certified when "
               "both proofs passed on a non-empty C. The verdict above rests on this run's own checks, not on the "
               "loop's."))
    growth = [r["round"] for r, g in zip(rounds, growth_rows(rounds)) if g]
    if growth:
        span = f"round {growth[0]}" if len(growth) == 1 else f"rounds {growth[0]}–{growth[-1]}"
        doc.para(T(f"{len(growth)} growth round(s) followed the first certificate ({span}, kind growth in the table): "
                   "each expanded the last certified network by Pareto steps toward a larger C and checked it again; "
                   "the largest certified set was kept."))


def _loop_held(doc: Doc, loop: dict, held: int | None) -> None:
    rounds = loop["rounds"]
    if held is not None:
        row = rounds[held]
        kind = "" if row["kind"] == "round" else f" ({row['kind']})"
        cov = [] if row["coverage"] is None else [T(", coverage "), N(100 * row["coverage"]), T(" % of the kernel")]
        doc.para(T(f"The model file holds the network certified in round {row['round']}{kind}: area of C "),
                 N(row["area_C"]), *cov, T("."))
    elif loop["best_round"] is not None:
        doc.para(B(f"The model file names round {loop['best_round']} as its certified round, but the record holds no "
                   "certified row of that round."))
    elif any(r["certified"] for r in rounds):
        doc.para(B("The loop record does not name the round whose network the model file holds."))
    elif rounds:
        doc.para(T(f"No round of the loop certified its network; the model file holds the network that the last "
                   f"round (round {rounds[-1]['round']}) checked."))


def loop_block(doc: Doc, cert: dict, figure_names: list[str]) -> None:
    """The learn-verify loop of pcbf-train --rounds: one table row per round, the round the file holds, the figure."""
    loop = loop_record(cert)
    if loop is None:
        return
    doc.subsection("Learn–verify loop")
    rounds = loop["rounds"]
    _loop_intro(doc, loop)
    if loop["skipped_rows"]:
        doc.para(B(f"{loop['skipped_rows']} malformed row(s) of the model file's loop record were left out."))
    held = loop_held_index(loop)
    _loop_held(doc, loop, held)
    if not rounds:
        doc.para(T("The loop record holds no well-formed round."))
        return
    with_kernel = any(r["coverage"] is not None for r in rounds)
    head = ["round", "kind", *(["coverage %", "leak"] if with_kernel else ["area of C"]), "min c", "cex", "proof",
            "certified", "seconds", "train m"]
    body = []
    growth = growth_rows(rounds)
    for i, r in enumerate(rounds):
        size = [[N(None if r["coverage"] is None else 100 * r["coverage"])], [N(r["leak"])]] if with_kernel \
            else [[N(r["area_C"])]]
        body.append([[N(r["round"])], [T("growth" if growth[i] else r["kind"])], *size, [N(r["min_margin"])], [N(r["counterexamples"])],
                     [T(r["proof"] or "n/a")], [B("yes (in file)")] if i == held else [N(r["certified"])],
                     [N(None if r["seconds"] is None else round(r["seconds"], 2))], [N(r["train_margin"])]])
    # A long loop in the smallest size, so that a certified report keeps to four pages.
    doc.table(head, body, "rl" + "r" * (len(head) - 6) + "llrr", size="scriptsize" if len(rounds) > 12 else "footnotesize")
    doc.para(T("Columns: min c = the smallest c on the loop's grid of C (n/a: C empty), cex = counterexamples found, "
               "proof = the interval proof of the condition (not run after a counterexample), train m = the margin "
               "training aimed for."))
    if "loop" in figure_names:
        doc.figures([("loop", figure_caption("loop", cert))], width="0.62\\linewidth")




def events_block(doc: Doc, cert: dict) -> None:
    """What training noticed about C (collapse, shrinking, the loop stopping on it) and the remedy it applied."""
    events = events_record(cert)
    if not events:
        return
    doc.subsection("Training events")
    doc.para(T(f"Training recorded {len(events)} event(s) where C collapsed, dipped or shrank, with the remedy it "
               "applied (a choice names which of two candidates it kept; the messages pcbf-train printed are in "
               "certificate.json, model.training.events):"))
    body = [[[N(e["step"])], [T(e["kind"])], [N(None if e["volume_fraction"] is None else 100 * e["volume_fraction"])],
             [T(e["remedy"] or "n/a")]] for e in events]
    doc.table(["step", "kind", "C / S %", "remedy"], body, "rlrl", size="footnotesize")
