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

Second bound, near the boundary of C (where violations live).  A pilot sample of PILOT_SAMPLES
points uniform on C (its own random stream) fixes tau, the ``layer_quantile`` quantile of h_theta
over the pilot.  Then a second, independent sample of N_L points is drawn i.i.d. uniform on the
layer L_tau = {x in B : 0 <= h_theta(x) <= tau} (rejection from the same box B).  tau is fixed
before the layer sample is drawn, so conditionally on tau, and hence unconditionally,

    with confidence 1 - beta over the layer sample,  P_{x ~ Uniform(L_tau)}[ c(x) < m ]  <=  ln(1/beta) / N_L.

Both statements together hold with confidence 1 - 2 beta (union bound).  The layer bound is stated
beside the first and never replaces it: the statistical level rests on the uniform sample of C.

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
    TASK_SAMPLES,
    SampleTask,
    combine_samples,
    nlp_from_points,
    sample_task,
    sample_tasks,
)

MIN_SAMPLES = 1000  # the floor of a statistical level (see the module docstring)
PILOT_SAMPLES = 20_000  # samples of C that fix the layer's tau
LAYER_QUANTILE = 0.02  # tau: this quantile of h_theta over the pilot (the layer holds about 2 % of C)
LAYER_SHARE = 0.1  # N_L = max(MIN_SAMPLES, LAYER_SHARE * N): about 5x the density of the first sample in the layer


@dataclass(frozen=True)
class StatisticalConfig:
    """What the statistical check does beside the uniform sample of C, and where its tasks run."""

    nlp_starts: int = 0  # IPOPT starts from the worst samples (spread apart)
    layer: bool = True  # the second sample, uniform on the layer {0 <= h_theta <= tau}
    layer_samples: int | None = None  # N_L (default max(MIN_SAMPLES, LAYER_SHARE * N))
    layer_quantile: float = LAYER_QUANTILE
    session: Any = None  # a certify.cluster.Session: the tasks run on its cluster (None: in-process)
    task_samples: int = TASK_SAMPLES  # accepted samples per task (the tasks depend on N and this, never on the cluster)

    def layer_count(self, samples: int) -> int:
        return int(self.layer_samples) if self.layer_samples is not None else max(MIN_SAMPLES, int(LAYER_SHARE * samples))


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


def layer_distribution_text(tau: float, quantile: float, pilot: int) -> str:
    """Return the layer sample's distribution in words."""
    return (f"uniform on the layer L = {{x : 0 <= h_theta(x) <= tau}}, tau = {tau:.6g} (the {quantile:g} quantile of "
            f"h_theta over a pilot of {pilot} samples uniform on C, drawn before and independently of this sample), "
            "by rejection from the same box")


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
    layer = f.get("layer") or {}
    if confirmed:
        if violations:
            worst = f["min_margin"] if f["min_margin"] is not None else math.nan  # NaN c at every violating sample
            return "failed", f"{violations} of {accepted} samples of C violate c >= {margin:g}; worst c = {worst:.4g}"
        if layer.get("violations"):
            return "failed", f"{layer['violations']} of {layer['samples']} samples of the layer near dC violate c >= {margin:g}"
        return "failed", "IPOPT from the worst samples found a re-checked counterexample"
    if violations or layer.get("violations"):
        return "inconclusive", "samples flagged but none confirmed by the re-check; no bound is stated"
    if accepted < samples:
        return "inconclusive", (f"only {accepted} of {samples} samples of C after {f['drawn']} draws (the cap; acceptance "
                                f"{f['acceptance']:.2e}): the sampler stopped early, no bound is stated")
    if not meaningful:
        return "inconclusive", (f"no violation in {accepted} samples of C, but eps = ln(1/beta)/N = {f['epsilon']:.3g} says "
                                f"nothing: no bound is stated (a statistical level needs eps < 1 and N >= {MIN_SAMPLES})")
    near = ""
    if layer.get("violation_bound") is not None:
        near = f"; near dC: P(violation) <= {layer['violation_bound']:.3g} over {layer['samples']} samples of the layer"
    return "passed", (f"no violation in {accepted} samples uniform on C: P(violation) <= {f['violation_bound']:.3g} with "
                      f"confidence 1 - {f['beta']:g}{near}")


def _task_fields(lo, hi, margin: float, config: StatisticalConfig, keep: int) -> dict:
    """The SampleTask fields every task of the first sample shares (quota, cap and generator aside)."""
    return {"lo": lo, "hi": hi, "margin": float(margin), "upper": math.inf, "keep": int(keep),
            "threads": 1 if config.session is not None else None}


def _run_sample(barrier: Barrier, samples: int, max_draws: int, fields: dict, stream: tuple[int, int],
                config: StatisticalConfig) -> dict:
    """One i.i.d. sample as tasks (in-process without a session), combined in task order; ``stream``: (id, seed)."""
    tasks = sample_tasks(samples, max_draws, fields, stream, config.task_samples)
    parts = run_tasks(config.session, sample_task, barrier, tasks)
    out = combine_samples(parts, barrier.system.n, int(fields["keep"]))
    out["tasks"] = len(tasks)
    return out


def _layer(barrier: Barrier, samples: int, beta: float, seed: int, fields: dict, config: StatisticalConfig) -> dict:
    """The pilot (fixes tau), then the layer sample: its figures and PAC bound, and its violating points."""
    t0 = time.perf_counter()
    pilot_task = SampleTask(**{**fields, "threads": None}, quota=PILOT_SAMPLES, max_draws=1000 * PILOT_SAMPLES,
                            seed=np.random.SeedSequence(int(seed), spawn_key=(1, 0)), return_h=True)
    pilot = sample_task(barrier, pilot_task)
    h = pilot["h_theta"][np.isfinite(pilot["h_theta"])]
    count = config.layer_count(samples)
    if len(h) < MIN_SAMPLES:
        return {"ran": False, "reason": f"the pilot found only {len(h)} samples of C", "pilot_samples": len(h),
                "requested": count, "violation_bound": None, "violations": 0, "bad": np.zeros((0, barrier.system.n))}
    tau = float(np.quantile(h, float(config.layer_quantile)))
    layer_fields = {**fields, "upper": tau}
    max_draws = int(min(10_000 * count, max(200_000_000, 500 * count)))
    out = _run_sample(barrier, count, max_draws, layer_fields, (2, seed), config)
    epsilon = pac_epsilon(out["accepted"], beta) if out["accepted"] else None
    full = out["accepted"] >= count and out["violations"] == 0 and epsilon is not None and epsilon < 1
    figures = {
        "ran": True, "tau": tau, "quantile": float(config.layer_quantile), "pilot_samples": int(len(h)),
        "samples": out["accepted"], "requested": count, "drawn": out["drawn"], "max_draws": max_draws,
        "acceptance": out["in_band_drawn"] / out["drawn"] if out["drawn"] else 0.0, "tasks": out["tasks"],
        "violations": out["violations"], "non_finite": out["non_finite"],
        "min_margin": float(out["worst_c"][0]) if len(out["worst_c"]) else None,
        "epsilon": epsilon, "violation_bound": epsilon if full else None, "beta": float(beta),
        "distribution": layer_distribution_text(tau, float(config.layer_quantile), int(len(h))),
        "seconds": time.perf_counter() - t0,
    }
    if not full and out["violations"] == 0:
        figures["reason"] = f"only {out['accepted']} of {count} layer samples after {out['drawn']} draws (the cap)"
    figures.update(bad=out["bad"], worst_c=out["worst_c"], worst_x=out["worst_x"])
    return figures


def _nlp(barrier: Barrier, main: dict, layer: dict, margin: float, seed: int, config: StatisticalConfig):
    """IPOPT from the worst samples of both samples (spread apart): figures and counterexamples."""
    lo, hi = barrier.system.lo, barrier.system.hi
    cand_x = np.concatenate([main["worst_x"], layer.get("worst_x", np.zeros((0, barrier.system.n)))])
    cand_c = np.concatenate([main["worst_c"], layer.get("worst_c", np.zeros(0))])
    starts = spread_worst(cand_x, cand_c, int(config.nlp_starts), (hi - lo) / 50.0)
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

    ``config`` adds the layer sample near dC, IPOPT from the worst samples, and the cluster session.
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
    layer = _layer(barrier, samples, beta, seed, fields, config) if config.layer else {}
    bad = np.concatenate([main["bad"], layer.get("bad", np.zeros((0, barrier.system.n)))])
    counterexamples = recheck(barrier, main["bad"], margin, "sampling") if len(main["bad"]) else []
    if len(layer.get("bad", [])):
        counterexamples += recheck(barrier, layer["bad"], margin, "layer-sampling")
    nlp_figures: dict = {"starts": 0}
    if config.nlp_starts and not counterexamples and not len(bad):
        nlp_figures, nlp_cex = _nlp(barrier, main, layer, margin, seed, config)
        counterexamples += nlp_cex
    figures = _figures(main, samples, max_draws, beta, margin, lo, hi)
    figures["nlp"] = nlp_figures
    if layer:
        figures["layer"] = {k: v for k, v in layer.items() if k not in ("bad", "worst_c", "worst_x")}
    figures["execution"] = {"tasks": main["tasks"], "where": config.session.description if config.session else "in-process"}
    status, summary = _status(figures, bool(counterexamples), figures["epsilon"] is not None
                              and figures["epsilon"] < 1.0 and main["accepted"] >= MIN_SAMPLES)
    return CheckResult("statistical", status, summary, time.perf_counter() - t0, figures, counterexamples[:100])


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
    layer = figures.get("layer") or {}
    if layer.get("violation_bound") is not None:
        nl, el = int(layer["samples"]), float(layer["violation_bound"])
        section["layer"] = {
            "samples": nl, "beta": beta, "violation_bound": el, "tau": float(layer["tau"]),
            "quantile": float(layer["quantile"]), "pilot_samples": int(layer["pilot_samples"]),
            "distribution": layer["distribution"], "draws": layer.get("drawn"),
            "statement": (f"With confidence 1 - {beta:g} over a second, independent sample of {nl} points "
                          f"({layer['distribution']}): P[c(x) < m] <= ln(1/beta)/N_L = {el:.4g} for x drawn from that "
                          f"layer distribution. Both statements hold together with confidence 1 - {2 * beta:g} "
                          "(union bound)."),
        }
    nlp = figures.get("nlp") or {}
    if nlp.get("starts"):
        section["nlp_starts"] = int(nlp["starts"])
    return section
