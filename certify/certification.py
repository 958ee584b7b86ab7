"""What a certification run was asked and what it found: ``CertifyOptions`` and ``Certification``.

``CertifyOptions`` is the frozen configuration of a run (validated before anything runs);
``Certification`` holds every check, the verdict, its level and exit code, and writes the
certificate dictionary (schema pcbf-verify-certificate, version 1; certify/certificate.schema.json).
``certify.run`` runs the checks and decides the verdict.
"""

from __future__ import annotations

import math
import platform
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any, Callable

import casadi
import numpy as np
import torch

import pcbf_verify
from certify.export import Barrier
from certify.results import CheckResult, Counterexample
from certify.statistical import MIN_SAMPLES, pac_epsilon, samples_for, statistical_section
from pcbf_verify.errors import InputError
from pcbf_verify.jsonsafe import json_safe

# Budgets past these are typing mistakes, not runs: they would exhaust memory (the grid's points are held at once)
# or run for days (1e9 samples is 100 times the committed quadrotor report's), and end in a traceback or a hang.
MAX_GRID = 10_000  # points per axis of the dense grid
MAX_STARTS = 1_000_000  # IPOPT starts
MAX_SAMPLES = 1_000_000_000  # samples of the statistical check, also those epsilon asks for

CONDITION = "c(x) = max over vertices v of U of grad h_theta(x) . (f(x) + g(x) v) + alpha(h_theta(x))"


@dataclass
class CertifyOptions:
    """Budgets and the acceptance rule of one certification run."""

    margin: float = 0.0
    grid: int = 1000
    starts: int = 100
    # The proof's budget is its time; the box cap bounds its memory (every decided box is kept for the report:
    # 12.8 million boxes of a 6-D proof peaked at 2.4 GB).  The learn-verify loop's round proof has a backstop of
    # 300 s (pcbf_verify.app.loop.LoopConfig): with the same here, a barrier the loop certified is confirmed by
    # pcbf-certify's defaults (a 3-D proof takes 40-100 s; the committed 6-D SOS barrier 210 s).
    proof_max_boxes: int = 20_000_000
    proof_max_seconds: float = 300.0
    accept_statistical: bool = False
    statistical_samples: int = 100_000
    beta: float = 1e-6
    seed: int = 0
    disturbance: float | None = None  # D >= 0 bounds |grad h_theta . d|: adds the robust check on {h_theta >= -D/gamma}
    # The verdict vacuous (certify.emptiness): vol(C) must reach min_volume * vol(X), and C must be shown non-empty.
    min_volume: float = 0.0
    allow_vacuous: bool = False  # exit code 0 instead of 5 for a vacuous verdict (the verdict still says vacuous)
    epsilon: float | None = None  # the PAC bound asked for: statistical_samples must be >= ceil(ln(1/beta)/epsilon)
    # The viability kernel for coverage and leak: None for the system's closed form where it has one, else a
    # pcbf_verify.groundtruth.KernelChoice (``--kernel analytic | hj | none``); never serialized itself.
    kernel: Any = None

    def validate(self) -> None:
        """Raise InputError with one line for an option a run cannot use."""
        if isinstance(self.margin, bool) or not (isinstance(self.margin, (int, float)) and math.isfinite(self.margin)
                                                 and self.margin >= 0):
            raise InputError(f"margin must be a finite number >= 0, got {self.margin!r}")
        if self.margin == 0:
            self.margin = 0.0  # -0.0 passes ">= 0"; no "-0" reaches the claim
        if not 2 <= int(self.grid) <= MAX_GRID:
            raise InputError(f"grid resolution must be in 2..{MAX_GRID}, got {self.grid!r}")
        if not 0 <= int(self.starts) <= MAX_STARTS:
            raise InputError(f"NLP starts must be in 0..{MAX_STARTS}, got {self.starts!r}")
        if int(self.proof_max_boxes) < 1 or not (self.proof_max_seconds > 0):
            raise InputError("the proof budget needs max boxes >= 1 and max seconds > 0")
        if not (isinstance(self.beta, (int, float)) and 0 < self.beta < 1):
            raise InputError(f"beta must lie in (0, 1), got {self.beta!r}")
        if isinstance(self.statistical_samples, bool) or int(self.statistical_samples) < MIN_SAMPLES:
            raise InputError(f"statistical samples must be >= {MIN_SAMPLES}, got {self.statistical_samples!r}: fewer "
                             "give a PAC bound ln(1/beta)/N that says (almost) nothing")
        if int(self.statistical_samples) > MAX_SAMPLES:
            raise InputError(f"statistical samples must be at most {MAX_SAMPLES}, got {self.statistical_samples!r}")
        if self.epsilon is not None:
            if isinstance(self.epsilon, bool) or not (isinstance(self.epsilon, (int, float)) and 0 < self.epsilon < 1):
                raise InputError(f"epsilon must lie in (0, 1), got {self.epsilon!r}")
            need = samples_for(float(self.epsilon), float(self.beta))
            if need > MAX_SAMPLES:
                raise InputError(f"epsilon {self.epsilon:g} at beta {self.beta:g} needs N = {need:.3g} samples, more "
                                 f"than the {MAX_SAMPLES} a run draws: ask for a larger epsilon")
            if int(self.statistical_samples) < need:
                raise InputError(
                    f"{int(self.statistical_samples)} samples give eps = ln(1/beta)/N = "
                    f"{pac_epsilon(int(self.statistical_samples), self.beta):.4g} > epsilon {self.epsilon:g} at beta "
                    f"{self.beta:g}: at least {need} samples are needed")
        if isinstance(self.min_volume, bool) or not (
            isinstance(self.min_volume, (int, float)) and math.isfinite(self.min_volume) and 0 <= self.min_volume < 1
        ):
            raise InputError(f"min volume must be a fraction of vol(X) in [0, 1), got {self.min_volume!r}")
        if not isinstance(self.allow_vacuous, (bool, np.bool_)):
            raise InputError(f"allow_vacuous must be True or False, got {self.allow_vacuous!r}")
        if self.disturbance is not None and not (
            isinstance(self.disturbance, (int, float)) and math.isfinite(self.disturbance) and self.disturbance >= 0
        ):
            raise InputError(f"the disturbance bound D must be a finite number >= 0, got {self.disturbance!r}")

    def required_samples(self) -> int:
        """Return the N a statistical level needs: the floor, and what epsilon asks for."""
        need = MIN_SAMPLES if self.epsilon is None else max(MIN_SAMPLES, samples_for(float(self.epsilon), float(self.beta)))
        return max(need, int(self.statistical_samples))


@dataclass
class Certification:
    """The outcome of a run: every check, the verdict, its level and exit code."""

    barrier: Barrier
    options: CertifyOptions
    checks: list[CheckResult]
    verdict: str
    level: str | None
    exit_code: int
    counterexamples: list[Counterexample]
    timings: dict[str, float]
    model_info: dict | None = None
    robust: dict | None = None  # the robust claim (--disturbance), its own status; never changes the verdict
    closed_loop: dict | None = None  # closed-loop study (pcbf_verify.filters.study), evidence only
    closed_loop_runs: list | None = None  # its SimulationResults (never serialized)
    closed_loop_plot: Callable[[], Any] | None = None  # draws their figure (set with the study; never serialized)
    created: str = field(default_factory=lambda: datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"))

    def check(self, name: str) -> CheckResult | None:
        """The check of that name, if it ran."""
        return next((c for c in self.checks if c.name == name), None)

    @property
    def artifacts(self) -> dict[str, dict]:
        """Each check's arrays for figures, by check name (never serialized)."""
        return {c.name: c.artifacts for c in self.checks}

    def to_dict(self) -> dict:
        """The certificate dictionary (schema pcbf-verify-certificate, version 1), JSON-able."""
        system = self.barrier.system
        margin = float(self.options.margin)
        return json_safe(
            {
                "schema": "pcbf-verify-certificate",
                "schema_version": 1,
                "verdict": self.verdict,
                "level": self.level,
                "exit_code": self.exit_code,
                "claim": {
                    "text": claim_text(self.barrier, margin),
                    "margin": margin,
                    "level_set": 0.0,
                    "alpha": self.barrier.alpha.to_dict(),
                    "condition": CONDITION,
                    "domain": {
                        "state_lo": system.lo.tolist(),
                        "state_hi": system.hi.tolist(),
                        "periodic": [bool(p) for p in system.periodic],
                    },
                },
                "model": self._model(),
                "system": {
                    "ref": system.reference,
                    "name": system.name,
                    "params": dict(system.params),
                    "fingerprint": system.fingerprint,
                    "state_names": list(system.state_names),
                    "input_names": list(system.input_names),
                    "vertices": np.asarray(system.inputs.vertices, dtype=float).tolist(),
                    "safe_set": system.safe_set or "",
                    "kernel_description": system.kernel_description or None,
                },
                "checks": [c.to_dict() for c in self.checks],
                "counterexamples": [c.to_dict() for c in self.counterexamples],
                "coverage": self._coverage(),
                "statistical": self._statistical(),
                "timings": {k: max(0.0, float(v)) for k, v in self.timings.items()},
                "seeds": {"seed": int(self.options.seed)},
                "versions": versions(),
                "created": self.created,
                # Optional keys (schema version 1 allows them absent): only what was run is stated.
                **({"robust": self.robust} if self.robust is not None else {}),
                **({"closed_loop": self.closed_loop} if self.closed_loop is not None else {}),
                **({"emptiness": self._emptiness()} if self.check("emptiness") is not None else {}),
                **({"required": self._required()} if self.check("required") is not None else {}),
            }
        )

    def _required(self) -> dict:
        """Whether C contains the system's required states (certify.required), behind a vacuous verdict too."""
        check = self.check("required")
        f = check.figures
        return {"status": check.status, "summary": check.summary,
                **{k: f.get(k) for k in ("required_boxes", "boxes", "boxes_evaluated", "undecided_boxes",
                                         "outside_point")}}

    def _emptiness(self) -> dict:
        """The emptiness evidence (certify.emptiness): points of C found, max h_theta, upper bound, volume."""
        check = self.check("emptiness")
        f = check.figures
        return {
            "status": check.status,
            "summary": check.summary,
            "vacuous": self.verdict == "vacuous",
            "allowed": bool(self.options.allow_vacuous),
            **{k: f.get(k) for k in ("reason", "nonempty", "proved_empty", "min_volume", "min_volume_unit",
                                     "state_volume", "points_found", "points_by_source", "witnesses",
                                     "max_h_theta_found", "max_h_theta_at", "max_h_theta_source",
                                     "h_theta_upper_bound", "volume", "volume_estimates", "ipopt", "interval")},
        }

    def _model(self) -> dict:
        info = dict(self.model_info or {})
        kind = self.barrier.kind
        architecture = info.get("architecture")
        if architecture is None:
            architecture = self.barrier.architecture()
        model = {"path": info.get("path"), "sha256": info.get("sha256"), "kind": kind, "architecture": architecture}
        if info.get("training") is not None:
            model["training"] = info["training"]
        return model

    def _coverage(self) -> dict | None:
        grid = self.check("grid")
        if grid is None or grid.figures.get("layout") != "grid" or len(self.barrier.system.lo) not in (2, 3):
            return None
        f = grid.figures
        return {
            "area_C": f.get("area_C"),
            "area_S": f.get("area_S"),
            "kernel_area": f.get("kernel_area"),
            "coverage": f.get("coverage"),
            "leak": f.get("leak"),
            "ground_truth": kernel_description(self.options, self.barrier.system),
        }

    def _statistical(self) -> dict | None:
        stat = self.check("statistical")
        # The bound exists only when no sample violated; otherwise there is nothing to state.
        if stat is None or stat.status != "passed" or stat.figures.get("violation_bound") is None:
            return None
        # The PAC statement of DESIGN.md, and the boundary sample's own statement beside it (certify.statistical).
        return statistical_section(stat.figures, self.options.epsilon)


def kernel_description(options: CertifyOptions, system) -> dict:
    """Where the kernel of the coverage figures came from: the KernelChoice's record, or the system's closed form."""
    choice = options.kernel
    if choice is not None:
        return dict(choice.description)
    if system.kernel is not None:
        return {"source": "analytic", "description": system.kernel_description or None,
                "area": None if system.kernel_area is None else float(system.kernel_area)}
    return {"source": "none"}


def claim_text(barrier: Barrier, margin: float) -> str:
    """The claim a certificate makes, in words."""
    system = barrier.system
    edge = [n for n, p in zip(system.state_names, system.periodic) if not p]
    text = (
        f"For every state x in X = {' x '.join(f'[{a:g}, {b:g}]' for a, b in zip(system.lo, system.hi))} "
        f"(componentwise box) with h_theta(x) >= 0: max over the {len(system.inputs.vertices)} vertices v of U of "
        f"grad h_theta(x) . (f(x) + g(x) v) + {barrier.alpha.gamma:g} h_theta(x) >= {margin:g}"
    )
    if edge:
        text += f"; and h_theta(x) < 0 on the faces of X along {', '.join(edge)}"
    if barrier.claims_inside_s and not barrier.below_h:
        # Not true by construction for this kind (certify/containment.py proves it): part of the claim.
        text += "; and h(x) >= 0 wherever h_theta(x) >= 0 in X (C inside S)"
    return text + "."


def versions() -> dict[str, str | None]:
    """Versions of the libraries a certificate depends on."""
    return {
        "pcbf_verify": pcbf_verify.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "casadi": casadi.__version__,
    }
