"""The verification appendix (Markdown and LaTeX), rendered from the certificate dictionary and figure names alone.

It states what the certificate shows and nothing more: every result sentence is computed from
the numbers beside it; an inconclusive run reads as inconclusive, a statistical one as statistical.
The layout is a paper's appendix: the result in one sentence, the claim as mathematics, one table of
checks, figures with captions, the closed loop, reproducibility and references; the rest of the
certificate stays in certificate.json (a supplementary table says where).
"""

from __future__ import annotations

from certify.appendix_captions import check_of, figure_caption, kernel_words, number
from certify.appendix_repro import references_block, reproducibility_block, supplementary_block
from certify.appendix_sim import closed_loop_block, counterexample_table, events_block, loop_block, robust_block
from certify.bib import cite_keys
from certify.render import GEQ, H_THETA, LEQ, B, C, Doc, M, N, Seg, T, mt, prose
from certify.required import vacuous_reason

BETA = M(r"$\beta$", r"$\beta$")
CHECK_LABELS = {"grid": "dense grid", "nlp": "NLP search (IPOPT)", "proof": "interval proof", "edge": "edge rule",
                "statistical": "sampling (PAC bound)", "emptiness": "C non-empty", "robust": "robust claim",
                "containment": "C inside S", "required": "required states in C"}
# Figures of the "Figures" section, paired two to a row in this order; the loop and closed-loop figures sit in
# their own sections.
PAIRED_FIGURES = ("sets", "margin", "proof", "robust_proof", "training")

# Every sentence below that states a result (a proof, a counterexample, coverage, what a filter did) is built
# from the numbers of the certificate it renders: a claim the numbers do not carry is not written.


def _proof_segments(cert: dict) -> list[Seg]:
    """What the proof and the edge checks recorded: status, boxes, volumes and bounds, as found in the certificate."""
    segs: list[Seg] = []
    proof, edge = check_of(cert, "proof"), check_of(cert, "edge")
    if proof is None:
        segs.append(T("The certificate records no proof check."))
    else:
        f = proof.get("figures") or {}
        segs += [T("Interval branch-and-bound with outward rounding "), cite_keys("moore2009interval"),
                 T(" (check proof): "), B(str(proof.get("status")))]
        parts: list[list[Seg]] = []
        if f.get("proved_boxes") is not None:
            parts.append([N(f["proved_boxes"]), T(" box(es) proved"),
                          *([T(" (volume "), N(f["proved_volume"]), T(")")] if f.get("proved_volume") is not None else [])])
        if f.get("outside_boxes") is not None:
            parts.append([N(f["outside_boxes"]), T(" outside C")])
        if f.get("undecided_boxes") is not None:
            parts.append([N(f["undecided_boxes"]), T(" undecided"),
                          *([T(" (volume "), N(f["undecided_volume"]), T(")")] if f.get("undecided_volume") else [])])
        if f.get("c_lower_bound") is not None:
            parts.append([T("c "), GEQ, T(" "), N(f["c_lower_bound"]), T(" on the proved boxes")])
        for i, part in enumerate(parts):
            segs += [T(": " if i == 0 else ", "), *part]
        segs.append(T("."))
    if edge is None:
        segs.append(T(" The certificate records no edge check."))
    else:
        f = edge.get("figures") or {}
        segs += [T(" Edge rule ("), H_THETA, T(" < 0 on the faces of X, check edge): "), B(str(edge.get("status")))]
        if f.get("h_theta_upper_bound") is not None:
            segs += [T(", "), H_THETA, T(" "), LEQ, T(" "), N(f["h_theta_upper_bound"]), T(" there")]
        segs.append(T("."))
    inside = check_of(cert, "containment")
    if inside is not None:  # a barrier not below h by construction (polynomial): C inside {h >= 0} was proved apart
        segs += [T(" C inside S ("), H_THETA, T(" "), GEQ, T(" 0 implies h "), GEQ, T(" 0 on X, check containment): "),
                 B(str(inside.get("status"))), T(".")]
    required = check_of(cert, "required")
    if required is not None:  # the system names states C must contain (certify.required)
        segs += [T(" Required states inside C (interval bounds, check required): "), B(str(required.get("status"))),
                 T(" ("), *prose(required.get("summary", "")), T(").")]
    return segs


def _confirmed_and_flagged(cert: dict) -> tuple[int, int]:
    """Return (counterexamples the certificate lists, grid points the grid flagged), both from the certificate."""
    flagged = (check_of(cert, "grid") or {}).get("figures", {}).get("violations")
    return len(cert.get("counterexamples", [])), int(flagged) if isinstance(flagged, (int, float)) else 0


def _coverage_phrase(cert: dict) -> list[Seg]:
    """'C covers 97.06 % of the analytic viability kernel (leak 0)', or why no coverage is stated."""
    cov = cert.get("coverage") or {}
    words, coverage, leak = kernel_words(cert), number(cov.get("coverage")), number(cov.get("leak"))
    if words is None or coverage is None:
        return [T("no coverage of a viability kernel is stated (no ground truth was used)")] if words is None else \
            [T(f"{words} holds no grid point, so no coverage is stated")]
    return [T("C covers "), N(100 * coverage), T(f" % of {words}"),
            T("" if leak is None else " (leak "), *([] if leak is None else [N(leak), T(")")])]


def _time_phrase(cert: dict) -> list[Seg]:
    total = number((cert.get("timings") or {}).get("total"))
    return [] if total is None else [T("; the checks took "), N(round(total, 2)), T(" s")]


def _system_words(cert: dict) -> list[Seg]:
    return [T("for the system "), C(cert["system"].get("name") or cert["system"].get("ref", "?"))]


def _sound_paragraphs(doc: Doc, cert: dict) -> None:
    proof, edge = check_of(cert, "proof"), check_of(cert, "edge")
    shown = (proof or {}).get("status") == "passed" and (edge or {}).get("status") == "passed"
    shown = shown and (check_of(cert, "containment") or {"status": "passed"}).get("status") == "passed"
    margin = [T(" with margin "), mt(f"m = {_num(cert['claim'].get('margin'))}")]
    if shown:
        doc.para(B("Verdict: certified (level: sound)."), T(" Interval branch-and-bound proved, "), *_system_words(cert),
                 T(", that the learned barrier satisfies the CBF condition under the input limits"), *margin,
                 T(" on all of "), mt(r"C = \{h_\theta \geq 0\}"), T(" and that "), mt(r"h_\theta < 0"),
                 T(" on the faces of "), mt("X"), T("; "), *_coverage_phrase(cert), *_time_phrase(cert), T("."))
        doc.para(*_proof_segments(cert), T(" Both passed, so the claim below holds on all of C."))
    else:
        doc.para(B("Verdict: certified (level: sound)."), T(" The certificate says so "), *_system_words(cert),
                 B(", but the checks recorded here do not both show passed: this certificate does not carry its level."))
        doc.para(*_proof_segments(cert))


def _statistical_paragraphs(doc: Doc, cert: dict) -> None:
    stat = cert.get("statistical") or {}
    segs = [B("Verdict: certified (level: statistical)."), T(" This is not a proof. ")]
    if stat:
        segs += [T("The checks confirmed "), N(len(cert.get("counterexamples", []))),
                 T(" counterexample(s), and the statistical check drew "), N(stat.get("samples")),
                 T(" i.i.d. samples of C, "), *_system_words(cert), T(": with confidence 1 − "), BETA, T(", "), BETA,
                 T(" = "), N(stat.get("beta")),
                 T(", the probability that a point of C drawn like the samples violates the condition is at most "),
                 N(stat.get("violation_bound")), T(" (the bound ln(1/"), BETA, T(")/N); "), *_coverage_phrase(cert),
                 *_time_phrase(cert), T(".")]
    else:
        segs += [T("The certificate holds no statistical record.")]
    doc.para(*segs)
    near = stat.get("boundary") if stat else None
    if near:  # the second sample, on the boundary of C (certify.statistical: its own distribution and bound)
        doc.para(T("A second, independent sample of "), N(near.get("samples")),
                 T(" points on the boundary of C ("), C(str(near.get("distribution", ""))), T("): with confidence 1 − "),
                 BETA, T(", a point drawn from that boundary distribution violates the condition with probability at "
                         "most "), N(near.get("violation_bound")), T(" (ln(1/"), BETA,
                 T(")/N_B). Both statements hold together with confidence 1 − 2"), BETA, T(" (union bound)."))
    doc.para(*_proof_segments(cert))


def _refuted_paragraph(doc: Doc, cert: dict) -> None:
    cex = cert.get("counterexamples", [])
    rechecked = sum(bool(c.get("rechecked")) for c in cex)
    worst = min((c["c"] for c in cex if isinstance(c.get("c"), (int, float))), default=None)
    segs = [B("Verdict: refuted."), T(" "), N(len(cex)), T(" counterexample(s) with "), H_THETA, T("(x) "), GEQ,
            T(" 0 and c(x) < m were found "), *_system_words(cert), T(", "), N(rechecked),
            T(" of them re-checked independently of the search that found them")]
    if worst is not None:
        segs += [T(" (smallest c = "), N(worst), T(")")]
    segs.append(T(": the claim is false." if rechecked else
                  ": none is re-checked, so the list alone does not show the claim false."))
    doc.para(*segs, T(" The barrier is not certified."))


def _verdict_block(doc: Doc, cert: dict) -> None:
    """The first paragraph (the result, to quote) and the evidence behind it."""
    verdict, level = cert["verdict"], cert.get("level")
    if verdict == "certified" and level == "sound":
        _sound_paragraphs(doc, cert)
    elif verdict == "certified":
        _statistical_paragraphs(doc, cert)
    elif verdict == "refuted":
        _refuted_paragraph(doc, cert)
    elif verdict == "vacuous":
        allowed = cert.get("exit_code") == 0
        doc.para(B(f"Verdict: vacuous (level: {level or 'none'})."),
                 T(" The claim below holds, but C is empty, not shown non-empty, smaller than the minimum volume, or "
                   "not shown to contain the system's required states: it protects nothing, and pcbf-certify exits 5 on it"),
                 T(" (here 0, because --allow-vacuous was given)." if allowed else "."),
                 T(" Evidence: "), *prose(vacuous_reason(cert)), T("."))
    else:
        confirmed, flagged = _confirmed_and_flagged(cert)
        segs = [B("Verdict: inconclusive."), T(" Counterexamples confirmed: "), N(confirmed), T(".")]
        if flagged and not confirmed:
            segs += [T(" The grid flagged "), N(flagged), T(" point(s) that the re-check did not confirm.")]
        doc.para(*segs, T(" This is not a certificate: the claim below is neither shown nor refuted ("),
                 *_system_words(cert)[1:], *_time_phrase(cert), T(")."))
        doc.para(*_proof_segments(cert))
    doc.extend(T(" Exit code of pcbf-certify: "), N(cert.get("exit_code")), T("."))


def _domain_math(cert: dict) -> tuple[str, list[Seg]]:
    """Return (LaTeX of X, words for the faces the edge rule speaks of)."""
    dom, names = cert["claim"]["domain"], cert["system"]["state_names"]
    boxes = [f"[{a:.6g}, {b:.6g}]" for a, b in zip(dom["state_lo"], dom["state_hi"])]
    x_tex = r" \times ".join(boxes) if len(boxes) <= 4 else ", ".join(
        rf"\mathrm{{{n}}} \in {b}" for n, b in zip(names, boxes))
    free = [n for n, p in zip(names, dom["periodic"]) if not p]
    periodic = [n for n, p in zip(names, dom["periodic"]) if p]
    faces = [T("the faces of X along " + ", ".join(free))] if free else [T("no face of X (every state is periodic)")]
    if periodic:
        faces.append(T(" (" + ", ".join(periodic) + " periodic: no faces along them)"))
    return x_tex, faces


def _claim_block(doc: Doc, cert: dict) -> None:
    """The claim as mathematics, with this run's numbers, and what it means."""
    claim, system, model = cert["claim"], cert["system"], cert.get("model") or {}
    alpha = claim.get("alpha") or {}
    linear = alpha.get("kind") == "linear"
    x_tex, faces = _domain_math(cert)
    vertices = system.get("vertices") or []
    doc.subsection("Claim")
    vert = [T(", inputs "), mt(r"u \in U"), T(" with the "), N(len(vertices)), T(" vertices ")]
    if 0 < len(vertices) <= 4:
        vert.append(mt(r"V(U) = \{" + ", ".join("(" + ", ".join(_num(v) for v in row) + ")" for row in vertices) + r"\}"))
    else:
        vert.append(mt("V(U)"))
    gamma = [T(", "), mt(rf"\gamma = {_num(alpha.get('gamma'))}")] if linear else \
        [T(", the class-K function "), mt(r"\alpha"), T(f" of kind {alpha.get('kind', '?')}")]
    box = [mt(f"X = {x_tex}"), T(f" (states {', '.join(system['state_names'])})")] if len(system["state_names"]) <= 4 \
        else [mt("X"), T(f" of the {len(system['state_names'])} states "), mt(x_tex)]
    doc.para(T("For the control-affine system "), mt(r"\dot x = f(x) + g(x)\,u"), T(" on the state box "), *box,
             *vert, *gamma,
             T(" and margin "), mt(f"m = {_num(claim.get('margin'))}"), T(", the certificate speaks of "),
             mt(r"C = \{x \in X : h_\theta(x) \geq 0\}"), T(" and of"))
    rate = r"\gamma\, h_\theta(x)" if linear else r"\alpha\big(h_\theta(x)\big)"
    body = (r"c(x) := \max_{v \in V(U)} \nabla h_\theta(x)^\top \big(f(x) + g(x)\, v\big) + " + rate +
            r" \;\geq\; m \quad \mbox{for all } x \in X \mbox{ with } h_\theta(x) \geq 0,")
    doc.equation(body, body)
    edge = r"h_\theta(x) < 0 \quad \mbox{on the faces of } X."
    doc.equation(edge, edge)
    kind = model.get("kind")
    arch = model.get("architecture") or {}
    hidden = arch.get("hidden") if isinstance(arch.get("hidden"), list) else None
    form = [T(" Here "), mt(r"h_\theta = h - \mathrm{MLP}_\theta^2"), T(" is a neural barrier"),
            T("" if not hidden else f" (hidden widths {', '.join(str(h) for h in hidden)}"
              + (f", {arch['activation']}" if isinstance(arch.get("activation"), str) else "")
              + (", a softplus output layer, so MLP > 0)" if arch.get("output") == "softplus" else ")")),
            T(", the parameterization of the Pareto CBF "), cite_keys("cao2024pcbf"), T(".")] if kind == "neural" else \
        [T(" Here "), H_THETA, T(" is a hand-written (analytic) expression.")]
    doc.para(T("The edge rule speaks of "), *faces,
             T(". Because "), mt("c"), T(" is affine in the input, its maximum over "), mt("U"),
             T(" is attained at a vertex, so the first line is the CBF condition under the input limits "),
             cite_keys("ames2017cbfqp", "ames2019cbf", "agrawal2021iccbf"),
             T(": a locally Lipschitz controller with values in "), mt("U"), T(" that enforces it renders "), mt("C"),
             T(" forward invariant, and the second line confines "), mt("C"), T(" to "), mt("X"), T("."), *form,
             T(" The true safe set "), mt(r"S = \{h \geq 0\}"), T(" is "),
             *prose(system.get("safe_set") or "{h >= 0}"), T("."))


def _num(value) -> str:
    """A number as LaTeX math source (for formulas written in both Markdown and LaTeX)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return r"\mbox{n/a}"
    text = f"{value:.4g}"
    if "e" in text:
        mant, exp = text.split("e")
        return (f"{mant} \\times " if mant != "1" else "") + f"10^{{{int(exp)}}}"
    return text


def _checks_block(doc: Doc, cert: dict) -> None:
    doc.subsection("Checks")
    checks = [c for c in cert.get("checks", []) if isinstance(c, dict)]
    if not checks:
        doc.para(T("No checks were run."))
        return
    doc.table(["check", "status", "result", "s"],
              [[CHECK_LABELS.get(c.get("name"), str(c.get("name"))), [B(str(c.get("status")))],
                prose(c.get("summary", "")), [N(round(float(c.get("seconds") or 0.0), 2))]] for c in checks],
              "llp{0.56\\linewidth}r", size="small")


def _counterexample_block(doc: Doc, cert: dict) -> None:
    doc.subsection("Counterexamples")
    cex = cert.get("counterexamples", [])
    if cex:
        doc.para(T(f"{len(cex)} point(s) with "), H_THETA, T("(x) "), GEQ, T(" 0 and c(x) < m."))
        counterexample_table(doc, cert, cex)
        return
    ran = [c["name"] for c in cert.get("checks", []) if c.get("status") not in ("skipped",)]
    _, flagged = _confirmed_and_flagged(cert)
    doc.para(T(f"No counterexample: the {len(ran)} check(s) that ran ({', '.join(ran) or 'none'}) confirmed none."),
             T(f" The grid flagged {flagged} point(s) that the re-check did not confirm." if flagged else ""))


def _no_kernel_paragraph(doc: Doc, cert: dict, source: dict) -> None:
    if source.get("source") == "none" and cert["system"].get("kernel_description"):
        reason = " (--kernel none, although the system has a closed form)"
    elif source.get("source") == "none":
        reason = (": the certificate records no closed form for this system and no HJ kernel (pcbf-certify "
                  "--kernel hj computes one for 2-D and 3-D systems with a box U)")
    else:
        reason = ""
    doc.para(T(f"No ground truth for the viability kernel was used in this run{reason}; coverage and leak are "
               "not reported."))


def _hj_paragraph(doc: Doc, source: dict) -> None:
    converged = source.get("converged")
    state = ("converged" if converged else "did NOT converge") if isinstance(converged, bool) else "has no record of converging"
    segs = [T("K comes from Hamilton–Jacobi reachability "), cite_keys("mitchell2005hj", "bansal2017hj"),
            T(" (hj-reachability "), T(str(source.get("hj_reachability"))),
            T(f") on a {'x'.join(str(g) for g in source.get('grid') or [])} grid, target "),
            T(str(source.get("target"))), T(", accuracy "), T(str(source.get("accuracy"))),
            T(f": the value function {state} after "), N(source.get("backward_time")),
            T(" s of backward time (horizon "), N(source.get("time_horizon")), T(" s, last change "),
            N(source.get("last_change")), T(", tolerance "), N(source.get("tolerance")),
            T("); volume of K on its grid "), N(source.get("area")), T("; cache key "), C(str(source.get("cache_key"))),
            T(" (read from the cache)." if source.get("from_cache") else " (solved for this run).")]
    if converged is False:
        segs.append(B(" A kernel that did not converge is larger than the true one: coverage reads low and leaks "
                      "are missed."))
    doc.para(*segs)


def _coverage_block(doc: Doc, cert: dict) -> None:
    """Coverage and leak in words, from the certificate's coverage entry and the record of where K came from."""
    doc.subsection("Coverage of the viability kernel")
    cov = cert.get("coverage") or {}
    source = cov.get("ground_truth") if isinstance(cov.get("ground_truth"), dict) else {}
    words = kernel_words(cert)
    coverage, leak = cov.get("coverage"), cov.get("leak")
    areas = [(label, cov.get(key)) for key, label in (("area_S", "S"), ("area_C", "C"), ("kernel_area", "K"))
             if number(cov.get(key)) is not None]
    area_segs = [T(" Volumes on the grid: ")] + [s for i, (label, v) in enumerate(areas)
                                                 for s in (T(("" if i == 0 else ", ") + f"vol({label}) = "), N(v))] + \
        [T(".")] if areas else []
    if words is None or cov.get("kernel_area") is None:
        _no_kernel_paragraph(doc, cert, source)
        if area_segs:
            doc.para(*area_segs[1:])
        return
    segs: list[Seg] = [T(f"Against K, {words}, counted on the grid check's points: ")]
    if coverage is None:
        segs += [B("K holds no point of the grid: coverage is undefined"),
                 T("" if leak is None else f", and all of C (volume {leak:.4g}) lies outside K.")]
    else:
        segs += [T("C covers "), N(100 * coverage), T(" % of K (vol(C ∩ K)/vol(K))")]
        if leak is None:
            segs.append(T("; the leak is not recorded."))
        elif leak > 0:
            segs += [T(" and leaks: a volume "), N(leak), T(" of C lies outside K, states from which every admissible "
                                                           "input leads out of S")]
            if source.get("source") == "hj":
                segs.append(T(" as far as the HJ grid resolves K (a leak of the order of one grid cell along K's "
                              "boundary can be the grid's own error)"))
            segs.append(T("."))
        else:
            segs.append(T("; no grid point of C lies outside K (leak 0)."))
    doc.para(*segs, *area_segs, T(" K, the viability kernel of S, is the largest subset of S that admissible inputs "
                                  "can keep invariant: a C that is invariant lies inside it."))
    if source.get("source") == "hj":
        _hj_paragraph(doc, source)
    elif source.get("source") == "analytic" or not source:
        description = source.get("description") or cert["system"].get("kernel_description")
        doc.para(T("K is the system's closed form"), *([T(": "), *prose(description), T(".")] if description else [T(".")]))


def _figures_block(doc: Doc, cert: dict, figure_names: list[str]) -> None:
    stems = [s for s in PAIRED_FIGURES if s in figure_names]
    stems += [s for s in figure_names if s not in stems and s not in ("loop", "closed_loop")]
    for i in range(0, len(stems), 2):
        doc.figures([(s, figure_caption(s, cert)) for s in stems[i:i + 2]])


def render_appendix(cert: dict, figure_names: list[str]) -> tuple[str, str]:
    """Return (Markdown, LaTeX fragment) of the verification appendix for a certificate and its figure stems."""
    figure_names = list(figure_names)
    doc = Doc()
    system = cert["system"]
    doc.section(f"Verification appendix: {system.get('name', system.get('ref', 'system'))}", "sec:pcbf-verification")
    _verdict_block(doc, cert)
    _claim_block(doc, cert)
    _checks_block(doc, cert)
    _counterexample_block(doc, cert)
    _coverage_block(doc, cert)
    if "sets" not in figure_names:
        doc.para(T("No set figure was drawn for this run."))
    _figures_block(doc, cert, figure_names)
    robust_block(doc, cert)
    closed_loop_block(doc, cert, figure_names)
    loop_block(doc, cert, figure_names)
    events_block(doc, cert)
    reproducibility_block(doc, cert)
    supplementary_block(doc, cert)
    references_block(doc)
    return doc.render()
