"""The certification run: grid, NLP, proof or statistical check, and the verdict.

The verdict never says more than was shown:

* any counterexample re-checked with the barrier's own float64 evaluation -> ``refuted`` (exit 1);
* interval proof of the condition and of the edge rule both passed -> ``certified``, level ``sound`` (exit 0);
* otherwise, the statistical check passed with a bound that says something (eps < 1, N >= the floor and
  >= what was asked for) and the user accepts it -> ``certified``, level ``statistical`` (exit 0);
* otherwise ``inconclusive`` (exit 3).

A claim that holds (either level above) on a C that is not shown non-empty, or whose estimated
volume is below ``min_volume`` vol(X), is ``vacuous`` (exit 5, 0 with ``allow_vacuous``), with the
level the claim was shown at; so is a run whose interval bounds prove h_theta < 0 on all of X
(the claim then holds vacuously, level sound).  See certify.emptiness.  So is a claim on a C not proved to
contain the system's required states (certify.required).  ``refuted`` always wins: a counterexample is itself a
point of C.

A check that raises is recorded with status ``error`` and can only make the verdict
inconclusive; it never counts as passed.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass
from typing import Callable

import numpy as np

from certify.certification import Certification, CertifyOptions
from certify.containment import prove_inside_safe_set
from certify.edge import prove_edge
from certify.emptiness import emptiness_check
from certify.export import Barrier
from certify.falsify import distinct, falsify
from certify.grid import grid_check, recheck
from certify.prove import prove
from certify.required import REQUIRED_SECONDS, prove_required
from certify.results import CheckResult, Counterexample
from certify.robust import robust_proof, robust_section
from certify.search import Budget
from certify.statistical import statistical_check, statistical_level_ok
from pcbf_verify.errors import InputError


def _error_check(name: str, exc: BaseException, seconds: float) -> CheckResult:
    """A check that raised: status error, with the exception's last line."""
    line = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
    tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
    return CheckResult(name, "error", f"the check raised {line}", seconds, {"traceback_tail": "".join(tb[-3:])[-2000:]})


Progress = Callable[..., None]


def _report(progress: Progress | None, stage: str, fraction: float) -> None:
    """Tell the progress callback ``progress(stage, fraction)``; a broken callback never stops a run."""
    if progress is None:
        return
    try:
        progress(stage, fraction)
    except Exception:  # progress display is cosmetic
        pass


def _stage_progress(progress: Progress | None, stage: str) -> Progress | None:
    """A callback for a sub-check: ``(done, total)``, ``(fraction)`` or ``(stage, ...)`` all go to ``progress``."""
    if progress is None:
        return None

    def forward(*args, **kwargs) -> None:
        try:
            if args and isinstance(args[0], str):
                progress(*args, **kwargs)
            else:
                progress(stage, *args, **kwargs)
        except Exception:
            pass

    return forward


def _run(name: str, fn: Callable[[], CheckResult], progress: Progress | None) -> CheckResult:
    """Run one check; an exception becomes an ``error`` result instead of ending the run."""
    _report(progress, name, 0.0)
    t0 = time.perf_counter()
    try:
        result = fn()
    except (KeyboardInterrupt, InputError):
        raise
    except Exception as exc:  # a failing check must not take the others (or the report) with it
        result = _error_check(name, exc, time.perf_counter() - t0)
    _report(progress, name, 1.0)
    return result


@dataclass(frozen=True)
class Checks:
    """The checks a certification runs, passed in as functions (defaults: the real ones).

    Tests and other provers swap one in (``Checks(prove=...)``) instead of patching modules.
    """

    grid: Callable[..., CheckResult] = grid_check
    nlp: Callable[..., CheckResult] = falsify
    prove: Callable[..., CheckResult] = prove
    prove_edge: Callable[..., CheckResult] = prove_edge
    statistical: Callable[..., CheckResult] = statistical_check
    emptiness: Callable[..., CheckResult] = emptiness_check
    containment: Callable[..., CheckResult] = prove_inside_safe_set
    required: Callable[..., CheckResult] = prove_required


def _recheck_all(barrier: Barrier, checks: list[CheckResult], margin: float) -> list[Counterexample]:
    """Every reported counterexample, re-checked here with the barrier's own evaluation; duplicates dropped."""
    confirmed: list[Counterexample] = []
    for check in checks:
        if not check.counterexamples:
            continue
        pts = np.array([ce.x for ce in check.counterexamples], dtype=float)
        again = recheck(barrier, pts, margin, check.name)
        sources = {tuple(ce.x): ce.source for ce in check.counterexamples}
        for ce in again:
            ce.source = sources.get(tuple(ce.x), check.name)
        confirmed += again
    system = barrier.system
    return distinct(confirmed, system.hi - system.lo)


def certify_barrier(
    barrier: Barrier,
    options: CertifyOptions | None = None,
    model_info: dict | None = None,
    progress: Progress | None = None,
    checks_used: Checks | None = None,
) -> Certification:
    """Run grid -> NLP -> proof (n <= MAX_PROOF_DIM) or statistical check and decide the verdict.

    ``progress(stage, fraction)`` is called as each stage starts (0.0) and ends (1.0);
    ``checks_used`` replaces the checks (default: the real ones).
    """
    run = checks_used or Checks()
    options = options or CertifyOptions()
    options.validate()
    if not barrier.smooth():
        # The claim uses grad h_theta; at a kink of |.|, min or max the one-sided gradient CasADi picks
        # says nothing about the other side, so the condition would not imply invariance there.
        raise InputError(f"{barrier.kind} barrier on '{barrier.system.name}': h_theta uses |.|, min or max, "
                         "but the certified condition needs a C^1 h_theta (write the safe set with soft_min)")
    wraps = barrier.not_periodic_state()
    if wraps is not None:
        # The claim skips the edge rule along a periodic state; without a 2 pi periodic h_theta, C leaves through it.
        raise InputError(f"{barrier.kind} barrier on '{barrier.system.name}': h_theta is not provably 2 pi periodic "
                         f"in the periodic state '{wraps}' (a polynomial needs sin/cos features of it), so C could "
                         "wrap around through its faces, where the edge rule is not checked")
    margin = float(options.margin)
    t_start = time.perf_counter()
    checks = _search_checks(run, barrier, options, progress)
    proof_passed = False
    if not _recheck_all(barrier, checks, margin):
        proof_passed = _proof_checks(run, barrier, options, progress, checks)
    counterexamples = _recheck_all(barrier, checks, margin)
    emptiness = None
    if not counterexamples:  # a counterexample is a point of C: refuted wins, and C's size does not matter then
        emptiness = _run("emptiness", lambda: _emptiness(run, barrier, checks, options), progress)
        checks.append(emptiness)
    required = None
    if not counterexamples and barrier.system.required:  # the states C must contain (certify.required)
        budget = Budget(int(options.proof_max_boxes), min(float(options.proof_max_seconds), REQUIRED_SECONDS))
        required = _run("required", lambda: run.required(barrier, budget), progress)
        checks.append(required)
    verdict, level, exit_code = decide_verdict(counterexamples, proof_passed, _statistical_level(checks, options),
                                               emptiness, options, required)
    robust = None
    if options.disturbance is not None:
        # After the verdict on purpose: the robust claim speaks of a larger set and must not move the nominal verdict.
        robust_check = _run("robust", lambda: robust_proof(barrier, float(options.disturbance), options,
                                                         _stage_progress(progress, "robust"), run),
                            progress)
        checks.append(robust_check)
        robust = robust_section(barrier, float(options.disturbance), robust_check)
    timings = {"total": time.perf_counter() - t_start}
    for c in checks:
        timings[c.name] = float(c.seconds)
    return Certification(barrier, options, checks, verdict, level, exit_code, counterexamples, timings, model_info,
                         robust=robust)


def _search_checks(run: Checks, barrier: Barrier, options: CertifyOptions, progress) -> list[CheckResult]:
    """The counterexample searches: the dense grid, then IPOPT started from the grid's worst points."""
    margin = float(options.margin)
    kernel_args = options.kernel.grid_arguments() if options.kernel is not None else {}
    grid = _run("grid", lambda: run.grid(barrier, margin=margin, resolution=int(options.grid),
                                         max_points=int(options.grid) ** 2, seed=options.seed, **kernel_args),
                progress)
    seeds = grid.artifacts.get("seed_points")
    nlp = _run("nlp", lambda: run.nlp(barrier, margin=margin, starts=int(options.starts), seed_points=seeds,
                                      seed=options.seed), progress)
    return [grid, nlp]


def _proof_checks(run: Checks, barrier: Barrier, options: CertifyOptions, progress, checks: list) -> bool:
    """The proof and the edge proof, then the statistical check where no proof closed; True: both proofs passed.

    Above MAX_PROOF_DIM states the prover answers "skipped" itself (the statistical level takes over).
    """
    margin = float(options.margin)
    budget = {"max_boxes": int(options.proof_max_boxes), "max_seconds": float(options.proof_max_seconds)}
    proof = _run("proof", lambda: run.prove(barrier, margin=margin, level=0.0,
                                            progress=_stage_progress(progress, "proof"), **budget), progress)
    checks.append(proof)
    proof_ran = proof.status != "skipped"
    proof_passed = False
    if proof.status in ("passed", "inconclusive"):  # the edge half is worth knowing even before the proof closes
        edge = _run("edge", lambda: run.prove_edge(barrier, level=0.0, **budget), progress)
        checks.append(edge)
        proof_passed = proof.status == "passed" and edge.status == "passed"
        if barrier.claims_inside_s and not barrier.below_h:  # C inside {h >= 0} is not by construction: prove it
            inside = _run("containment", lambda: run.containment(barrier, **budget), progress)
            checks.append(inside)
            if inside.status != "passed":
                return False  # no level of the claim stands while C may leave S (nothing samples this half)
    # The statistical check stands in where no proof ran, and where the user accepts it after an unfinished proof.
    if not _recheck_all(barrier, checks, margin) and not proof_passed and (not proof_ran or options.accept_statistical):
        checks.append(_run("statistical", lambda: run.statistical(
            barrier, margin=margin, samples=options.required_samples(), beta=float(options.beta), seed=options.seed),
            progress))
    return proof_passed


def _statistical_level(checks: list[CheckResult], options: CertifyOptions) -> bool:
    """Return whether the run's statistical check supports a statistical level the user accepts."""
    stat = next((c for c in checks if c.name == "statistical"), None)
    return bool(options.accept_statistical and stat is not None and stat.status == "passed"
                and statistical_level_ok(stat.figures, options.required_samples()))


def _emptiness(run: Checks, barrier: Barrier, checks: list[CheckResult], options: CertifyOptions) -> CheckResult:
    """Return the emptiness check (certify.emptiness) with the run's budgets: NLP starts, proof boxes and seconds."""
    return run.emptiness(barrier, checks, min_volume=float(options.min_volume), starts=int(options.starts),
                           seed=options.seed, beta=float(options.beta), max_boxes=int(options.proof_max_boxes),
                           max_seconds=float(options.proof_max_seconds))


def decide_verdict(counterexamples: list, proof_passed: bool, statistical: bool, emptiness: CheckResult | None,
                   options: CertifyOptions, required: CheckResult | None = None) -> tuple[str, str | None, int]:
    """Return (verdict, level, exit code) from what the checks showed.

    refuted (1) wins; a claim shown at level sound or statistical is certified (0) only when the
    emptiness check passed (C shown non-empty, its volume estimate >= min_volume), else vacuous
    (5, or 0 with allow_vacuous); C proved empty makes the claim hold vacuously at level sound even
    when the proof of the condition did not finish; an emptiness check that raised can only make
    the verdict inconclusive (3), as every check that raises.  ``required`` (certify.required, only for a system
    with required states) must pass as well: a C not shown to contain them protects the wrong states (vacuous).
    """
    if counterexamples:
        return "refuted", None, 1
    vacuous_code = 0 if options.allow_vacuous else 5
    status = emptiness.status if emptiness is not None else "error"
    proved_empty = emptiness is not None and bool(emptiness.figures.get("proved_empty"))
    level = "sound" if proof_passed else ("statistical" if statistical else None)
    if status == "error":
        return "inconclusive", None, 3
    if level is None:
        # h_theta < 0 on all of X, rigorously: no state satisfies h_theta >= 0 (and none on the edge of X).
        return ("vacuous", "sound", vacuous_code) if proved_empty else ("inconclusive", None, 3)
    if required is not None and required.status == "error":
        return "inconclusive", None, 3
    if status == "passed" and (required is None or required.status == "passed"):
        return "certified", level, 0
    return "vacuous", level, vacuous_code
