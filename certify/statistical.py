"""Statistical check: N i.i.d. uniform samples of C and the PAC bound on the violating fraction.

With no violation among N i.i.d. samples, P(violation) <= ln(1/beta)/N holds with
confidence 1 - beta (the probability that a set of measure eps escapes N samples
is (1 - eps)^N <= exp(-eps N)).  The bound is stated only when no sample violates.
"""

from __future__ import annotations

import math
import time

import numpy as np

from certify.export import Barrier
from certify.grid import FastEvaluator, recheck, sampling_box
from certify.results import CheckResult


def statistical_check(
    barrier: Barrier,
    margin: float = 0.0,
    samples: int = 100_000,
    beta: float = 1e-6,
    seed: int = 0,
    max_draws: int | None = None,
) -> CheckResult:
    """Uniform rejection samples of C from a box that holds C; passed with the PAC bound if none violates."""
    t0 = time.perf_counter()
    samples = int(samples)
    if samples < 1:
        raise ValueError("the statistical check needs at least one sample")
    if not (0.0 < beta < 1.0):
        raise ValueError("beta must lie in (0, 1)")
    system = barrier.system
    lo, hi = sampling_box(barrier)
    rng = np.random.default_rng(seed)
    evaluator = FastEvaluator(barrier)
    # A thin C needs many draws per sample; past the cap the check says so instead of running for hours.
    max_draws = int(max_draws or min(1000 * samples, 20_000_000))
    drawn, accepted, violations, non_finite = 0, 0, 0, 0
    worst_c, worst_x = math.inf, None
    bad: list[np.ndarray] = []
    batch = max(4096, min(200_000, 2 * samples))
    while accepted < samples and drawn < max_draws:
        pts = system.sample_box(rng, batch, lo, hi)
        drawn += batch
        ev = evaluator.evaluate(pts, keep=("h_theta",))
        h, c = ev["h_theta"], ev["c"]
        # Non-finite h_theta cannot be shown outside C: such a sample counts as in C and violating.
        in_c = (h >= 0) | ~np.isfinite(h)
        idx = np.flatnonzero(in_c)[: samples - accepted]  # exactly N accepted samples, in draw order
        accepted += len(idx)
        cs = c[idx]
        viol = ~(cs >= margin)  # NaN counts as a violation
        violations += int(viol.sum())
        non_finite += int((~np.isfinite(cs) | ~np.isfinite(h[idx])).sum())
        if len(idx) and np.isfinite(cs).any():
            j = int(np.nanargmin(cs))
            if cs[j] < worst_c:
                worst_c, worst_x = float(cs[j]), pts[idx[j]]
        if viol.any() and len(bad) < 100:
            bad += list(pts[idx[viol]][: 100 - len(bad)])
    counterexamples = recheck(barrier, np.array(bad), margin, "sampling") if bad else []
    acceptance = accepted / drawn if drawn else 0.0
    bound = math.log(1.0 / beta) / accepted if accepted and violations == 0 else None
    figures = {
        "samples": accepted,
        "requested": samples,
        "drawn": drawn,
        "acceptance": acceptance,
        "beta": float(beta),
        "confidence": 1.0 - float(beta),
        "violations": violations,
        "non_finite": non_finite,
        "min_margin": worst_c if math.isfinite(worst_c) else None,
        "worst_x": worst_x.tolist() if worst_x is not None else None,
        "violation_bound": bound,
        "margin": float(margin),
        "sample_box": {"lo": lo.tolist(), "hi": hi.tolist()},
    }
    if counterexamples:
        status = "failed"
        summary = f"{violations} of {accepted} samples of C violate c >= {margin:g}; worst c = {worst_c:.4g}"
    elif violations:
        status = "inconclusive"
        summary = f"{violations} samples flagged but none confirmed by the re-check; no bound is stated"
    elif accepted < samples:
        status = "inconclusive"
        summary = f"only {accepted} of {samples} samples of C after {drawn} draws (acceptance {acceptance:.2e}); no bound is stated"
    else:
        status = "passed"
        summary = f"no violation in {accepted} samples of C: P(violation) <= {bound:.3g} with confidence 1 - {beta:g}"
    return CheckResult("statistical", status, summary, time.perf_counter() - t0, figures, counterexamples)
