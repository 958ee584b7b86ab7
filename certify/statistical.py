"""Statistical check: N i.i.d. uniform samples of C, the PAC bound on the violating fraction, and a second bound near dC.

With no violation among N i.i.d. samples, P(violation) <= ln(1/beta)/N holds with
confidence 1 - beta (the probability that a set of measure eps escapes N samples
is (1 - eps)^N <= exp(-eps N)).  The bound is stated only when no sample violates.

The samples are uniform on C: rejection from a box that holds C (``certify.grid.sampling_box``).
So the statement is about that distribution, not about every point of C:

    with confidence 1 - beta over the draw,  P_{x ~ Uniform(C)}[ c(x) < m ]  <=  eps = ln(1/beta) / N.

A statistical level needs a bound that says something (``statistical_level_ok``): eps < 1 and
N >= MIN_SAMPLES.  The floor is 1000 samples: at the weakest confidence a CI gate should accept
(beta = 0.05) that gives eps <= ln(20)/1000 = 0.3 %, and at the default beta = 1e-6 eps <= 1.4 %;
below it, a statement such as "P(violation) <= 13.8" (--samples 1) carries no information, and a
mistyped --samples would pass a gate on almost no evidence.  For N >= 1000, eps < 1 holds for every
beta a float can hold (ln(1/5e-324) < 745), and the check on eps stays as a second guard.

Second bound, on the boundary of C (where violations live).  A second, independent sample of N_B
points is drawn i.i.d. from the distribution D_B: u uniform on C (rejection from the same box B),
a direction d = z/|z| with z ~ N(0, diag(w)^2) (w: the half-widths of B), and the point found by
32 bisection steps on the segment from u to where the ray leaves B, keeping the end with
h_theta >= 0 (certify/sampling_tasks.py).  Every such point is in C and on dC up to 2^-32 of its
ray's length.  For that distribution, stated as its own claim,

    with confidence 1 - beta over the boundary sample,  P_{x ~ D_B}[ c(x) < m ]  <=  ln(1/beta) / N_B.

Both statements together hold with confidence 1 - 2 beta (union bound).  The boundary bound is
stated beside the first and never replaces it: the statistical level rests on the uniform sample
of C, as DESIGN.md says.  D_B puts all its mass on dC, where uniform samples of C put almost none.

Scale: both samples are coarse tasks (certify/sampling_tasks.py, fixed quotas, one random stream
per task, bounded memory) that run in-process or on a Dask cluster (certify/cluster.py) with the
same samples; IPOPT then starts from the ``nlp_starts`` worst samples (spread apart), as tasks too.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from certify.cluster import run_tasks
from certify.export import Barrier
from certify.grid import recheck, sampling_box, spread_worst
from certify.results import CheckResult
from certify.sampling_tasks import (
    BISECTION_STEPS,
    TASK_SAMPLES,
    boundary_task,
    combine_samples,
    nlp_from_points,
    sample_task,
    sample_tasks,
)

MIN_SAMPLES = 1000  # the floor of a statistical level (see the module docstring)
BOUNDARY_SHARE = 0.1  # N_B = max(MIN_SAMPLES, BOUNDARY_SHARE * N)


@dataclass(frozen=True)
class StatisticalConfig:
    """What the statistical check does beside the uniform sample of C, and where its tasks run."""

    nlp_starts: int = 0  # IPOPT starts from the worst samples (spread apart)
    boundary: bool = True  # the second sample, i.i.d. points on dC (D_B of the module docstring)
    boundary_samples: int | None = None  # N_B (default max(MIN_SAMPLES, BOUNDARY_SHARE * N))
    session: Any = None  # a certify.cluster.Session: the tasks run on its cluster (None: in-process)
    task_samples: int = TASK_SAMPLES  # accepted samples per task (the tasks depend on N and this, never on the cluster)

    def boundary_count(self, samples: int) -> int:
        if self.boundary_samples is not None:
            return int(self.boundary_samples)
        return max(MIN_SAMPLES, int(BOUNDARY_SHARE * samples))


def pac_epsilon(samples: int, beta: float) -> float:
    """Return eps = ln(1/beta)/N, the PAC bound on P(violation) after N violation-free samples."""
    return math.log(1.0 / float(beta)) / int(samples)


def samples_for(epsilon: float, beta: float) -> int:
    """Return the least N with ln(1/beta)/N <= epsilon, i.e. ceil(ln(1/beta)/epsilon)."""
    if not (0.0 < epsilon < 1.0) or not (0.0 < beta < 1.0):
        raise ValueError("epsilon and beta must lie in (0, 1)")
    n = max(1, math.ceil(math.log(1.0 / beta) / epsilon))
    while pac_epsilon(n, beta) > epsilon:  # floating-point rounding of the quotient
        n += 1
    return n


def distribution_text(lo, hi) -> str:
    """Return the sampling distribution in words, with the rejection box."""
    box = " x ".join(f"[{a:.6g}, {b:.6g}]" for a, b in zip(lo, hi))
    return f"uniform on C, by rejection from the box {box}, which contains C"


def boundary_distribution_text(lo, hi) -> str:
    """Return the boundary sample's distribution D_B in words."""
    box = " x ".join(f"[{a:.6g}, {b:.6g}]" for a, b in zip(lo, hi))
    return (f"D_B: points on dC, each from a start u uniform on C (rejection from the box {box}), a direction "
            f"z/|z| with z ~ N(0, diag(half-widths)^2), and {BISECTION_STEPS} bisection steps on the segment from u to "
            "where the ray leaves the box, keeping the end with h_theta >= 0")


def statistical_level_ok(figures: dict, required_samples: int = MIN_SAMPLES) -> bool:
    """Return whether a passed statistical check's figures support a statistical level.

    All N requested samples were accepted (no early stop at max_draws), N >= max(MIN_SAMPLES,
    required_samples), no sample violated, and the bound eps = ln(1/beta)/N is below 1.
    """
    try:
        samples, requested = int(figures["samples"]), int(figures["requested"])
        bound = figures.get("violation_bound")
        violations = int(figures.get("violations", 0))
    except (KeyError, TypeError, ValueError):
        return False
    return (
        bound is not None
        and math.isfinite(bound)
        and bound < 1.0
        and violations == 0
        and samples >= requested
        and samples >= max(MIN_SAMPLES, int(required_samples))
    )


def _status(f: dict, confirmed: bool, meaningful: bool) -> tuple[str, str]:
    """The statistical check's status and one-line summary from its figures."""
    accepted, samples, violations, margin = f["samples"], f["requested"], f["violations"], f["margin"]
    near = f.get("boundary") or {}
    if confirmed:
        if violations:
            worst = f["min_margin"] if f["min_margin"] is not None else math.nan  # NaN c at every violating sample
            return "failed", f"{violations} of {accepted} samples of C violate c >= {margin:g}; worst c = {worst:.4g}"
        if near.get("violations"):
            return "failed", f"{near['violations']} of {near['samples']} samples on dC violate c >= {margin:g}"
        return "failed", "IPOPT from the worst samples found a re-checked counterexample"
    if violations or near.get("violations"):
        return "inconclusive", "samples flagged but none confirmed by the re-check; no bound is stated"
    if accepted < samples:
        return "inconclusive", (f"only {accepted} of {samples} samples of C after {f['drawn']} draws (the cap; acceptance "
                                f"{f['acceptance']:.2e}): the sampler stopped early, no bound is stated")
    if not meaningful:
        return "inconclusive", (f"no violation in {accepted} samples of C, but eps = ln(1/beta)/N = {f['epsilon']:.3g} says "
                                f"nothing: no bound is stated (a statistical level needs eps < 1 and N >= {MIN_SAMPLES})")
    on_dc = ""
    if near.get("violation_bound") is not None:
        on_dc = f"; on dC (D_B, {near['samples']} samples): P(violation) <= {near['violation_bound']:.3g}"
    return "passed", (f"no violation in {accepted} samples uniform on C: P(violation) <= {f['violation_bound']:.3g} with "
                      f"confidence 1 - {f['beta']:g}{on_dc}")


def _task_fields(lo, hi, margin: float, config: StatisticalConfig, keep: int) -> dict:
    """The SampleTask fields every task of the first sample shares (quota, cap and generator aside)."""
    return {"lo": lo, "hi": hi, "margin": float(margin), "upper": math.inf, "keep": int(keep),
            "threads": 1 if config.session is not None else None}


def _run_sample(barrier: Barrier, samples: int, max_draws: int, fields: dict, stream: tuple[int, int],
                config: StatisticalConfig) -> dict:
    """One i.i.d. sample as tasks (in-process without a session), combined in task order; ``stream``: (id, seed).

    Stream 0 is the uniform sample of C (``sample_task``), stream 1 the boundary sample (``boundary_task``).
    """
    tasks = sample_tasks(samples, max_draws, fields, stream, config.task_samples)
    parts = run_tasks(config.session, boundary_task if stream[0] == 1 else sample_task, barrier, tasks)
    out = combine_samples(parts, barrier.system.n, int(fields["keep"]))
    out["tasks"] = len(tasks)
    return out


def _boundary(barrier: Barrier, samples: int, beta: float, seed: int, fields: dict, config: StatisticalConfig) -> dict:
    """The boundary sample (i.i.d. from D_B): its figures and PAC bound, its worst and its violating points."""
    t0 = time.perf_counter()
    count = config.boundary_count(samples)
    max_draws = int(min(1000 * count, max(20_000_000, 100 * count)))
    out = _run_sample(barrier, count, max_draws, fields, (1, seed), config)
    epsilon = pac_epsilon(out["accepted"], beta) if out["accepted"] else None
    full = out["accepted"] >= count and out["violations"] == 0 and epsilon is not None and epsilon < 1
    figures = {
        "samples": out["accepted"], "requested": count, "start_draws": out["drawn"], "max_draws": max_draws,
        "bisection_steps": BISECTION_STEPS, "tasks": out["tasks"], "violations": out["violations"],
        "non_finite": out["non_finite"], "h_theta_max": out["h_theta_max"],
        "min_margin": float(out["worst_c"][0]) if len(out["worst_c"]) else None,
        "epsilon": epsilon, "violation_bound": epsilon if full else None, "beta": float(beta),
        "distribution": boundary_distribution_text(fields["lo"], fields["hi"]),
        "seconds": time.perf_counter() - t0,
    }
    if not full and out["violations"] == 0:
        figures["reason"] = f"only {out['accepted']} of {count} boundary samples after {out['drawn']} start draws (the cap)"
    figures.update(bad=out["bad"], worst_c=out["worst_c"], worst_x=out["worst_x"])
    return figures


def nlp_from_worst(barrier: Barrier, worst_x: np.ndarray, worst_c: np.ndarray, margin: float, seed: int,
                   config: StatisticalConfig):
    """IPOPT from the ``config.nlp_starts`` worst samples, spread apart: (figures, counterexamples)."""
    lo, hi = barrier.system.lo, barrier.system.hi
    starts = spread_worst(worst_x, worst_c, int(config.nlp_starts), (hi - lo) / 50.0)
    if len(starts) == 0:
        return {"starts": 0}, []
    return nlp_from_points(barrier, starts, margin, seed, config.session)


def statistical_check(
    barrier: Barrier,
    margin: float = 0.0,
    samples: int = 100_000,
    beta: float = 1e-6,
    seed: int = 0,
    max_draws: int | None = None,
    config: StatisticalConfig | None = None,
) -> CheckResult:
    """Uniform rejection samples of C from a box that holds C; passed with the PAC bound if none violates.

    ``config`` adds the boundary sample on dC, IPOPT from the worst samples, and the cluster session.
    """
    t0 = time.perf_counter()
    config = config or StatisticalConfig()
    samples = int(samples)
    if samples < 1:
        raise ValueError("the statistical check needs at least one sample")
    if not (0.0 < beta < 1.0):
        raise ValueError("beta must lie in (0, 1)")
    lo, hi = sampling_box(barrier)
    # A thin C needs many draws per sample; past the cap the check says so instead of running for hours.
    max_draws = int(max_draws or min(1000 * samples, max(20_000_000, 100 * samples)))
    fields = _task_fields(lo, hi, margin, config, 2 * int(config.nlp_starts) + 100)
    main = _run_sample(barrier, samples, max_draws, fields, (0, seed), config)
    near = _boundary(barrier, samples, beta, seed, fields, config) if config.boundary else {}
    bad = np.concatenate([main["bad"], near.get("bad", np.zeros((0, barrier.system.n)))])
    counterexamples = recheck(barrier, main["bad"], margin, "sampling") if len(main["bad"]) else []
    if len(near.get("bad", [])):
        counterexamples += recheck(barrier, near["bad"], margin, "boundary-sampling")
    nlp_figures: dict = {"starts": 0}
    worst_x = np.concatenate([main["worst_x"], near.get("worst_x", np.zeros((0, barrier.system.n)))])
    worst_c = np.concatenate([main["worst_c"], near.get("worst_c", np.zeros(0))])
    if config.nlp_starts and not counterexamples and not len(bad):  # a sample already refutes: no search needed
        nlp_figures, nlp_cex = nlp_from_worst(barrier, worst_x, worst_c, margin, seed, config)
        counterexamples += nlp_cex
    figures = _figures(main, samples, max_draws, beta, margin, lo, hi)
    figures["nlp"] = nlp_figures
    if near:
        figures["boundary"] = {k: v for k, v in near.items() if k not in ("bad", "worst_c", "worst_x")}
    figures["execution"] = {"tasks": main["tasks"], "where": config.session.description if config.session else "in-process"}
    status, summary = _status(figures, bool(counterexamples), figures["epsilon"] is not None
                              and figures["epsilon"] < 1.0 and main["accepted"] >= MIN_SAMPLES)
    artifacts = {"worst_x": worst_x, "worst_c": worst_c}  # the worst samples of both (never serialized)
    return CheckResult("statistical", status, summary, time.perf_counter() - t0, figures, counterexamples[:100],
                       artifacts)


def _figures(main: dict, samples: int, max_draws: int, beta: float, margin: float, lo, hi) -> dict:
    """The first sample's figures; the bound only with no violation, all N drawn, N at the floor and eps < 1."""
    accepted = main["accepted"]
    epsilon = pac_epsilon(accepted, beta) if accepted else None
    meaningful = epsilon is not None and epsilon < 1.0 and accepted >= MIN_SAMPLES
    bound = epsilon if main["violations"] == 0 and accepted >= samples and meaningful else None
    return {
        "samples": accepted,
        "requested": samples,
        "drawn": main["drawn"],
        "max_draws": max_draws,
        "in_C_drawn": main["in_band_drawn"],
        "acceptance": main["in_band_drawn"] / main["drawn"] if main["drawn"] else 0.0,
        "beta": float(beta),
        "confidence": 1.0 - float(beta),
        "violations": main["violations"],
        "non_finite": main["non_finite"],
        "min_margin": float(main["worst_c"][0]) if len(main["worst_c"]) else None,
        "worst_x": main["worst_x"][0].tolist() if len(main["worst_x"]) else None,
        "violation_bound": bound,
        "epsilon": epsilon,
        "margin": float(margin),
        "sample_box": {"lo": np.asarray(lo).tolist(), "hi": np.asarray(hi).tolist()},
        "distribution": distribution_text(lo, hi),
        "min_samples": MIN_SAMPLES,
    }


def statistical_section(figures: dict, requested_epsilon: float | None) -> dict:
    """The certificate's ``statistical`` section from a passed check's figures: the PAC statement(s), stated exactly."""
    n, beta, eps = int(figures["samples"]), float(figures["beta"]), float(figures["violation_bound"])
    distribution = figures.get("distribution") or "uniform on C, by rejection from a box that contains C"
    section = {
        "samples": n,
        "beta": beta,
        "violation_bound": eps,
        "epsilon": eps,
        "confidence": 1.0 - beta,
        "requested_epsilon": None if requested_epsilon is None else float(requested_epsilon),
        "distribution": distribution,
        "sample_box": figures.get("sample_box"),
        "draws": figures.get("drawn"),
        "statement": (f"With confidence 1 - beta = 1 - {beta:g} over the {n} samples ({distribution}): "
                      f"P[c(x) < m] <= eps = ln(1/beta)/N = {eps:.4g} for x drawn from that distribution. "
                      "This bounds the violating fraction of C; it is not a proof for every point."),
    }
    near = figures.get("boundary") or {}
    if near.get("violation_bound") is not None:
        nb, eb = int(near["samples"]), float(near["violation_bound"])
        section["boundary"] = {
            "samples": nb, "beta": beta, "violation_bound": eb, "distribution": near["distribution"],
            "bisection_steps": int(near["bisection_steps"]), "draws": near.get("start_draws"),
            "statement": (f"With confidence 1 - {beta:g} over a second, independent sample of {nb} points on dC "
                          f"({near['distribution']}): P[c(x) < m] <= ln(1/beta)/N_B = {eb:.4g} for x drawn from D_B. "
                          f"Both statements hold together with confidence 1 - {2 * beta:g} (union bound)."),
        }
    nlp = figures.get("nlp") or {}
    if nlp.get("starts"):
        section["nlp_starts"] = int(nlp["starts"])
    return section
