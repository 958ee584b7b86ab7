"""What every check returns, so the verdict and the reports read one shape."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

STATUSES = ("passed", "failed", "inconclusive", "skipped", "error")


@dataclass
class Counterexample:
    """A point with h_theta(x) >= 0 and c(x) < margin, re-checked independently of its search."""

    x: list[float]
    h_theta: float
    c: float
    source: str  # "grid", "nlp", "sampling", "proof"
    rechecked: bool = False

    def to_dict(self) -> dict:
        return {"x": list(map(float, self.x)), "h_theta": float(self.h_theta), "c": float(self.c), "source": self.source, "rechecked": bool(self.rechecked)}


@dataclass
class CheckResult:
    """One check: its status, a one-line summary, its figures (JSON-able) and counterexamples.

    ``artifacts`` carries arrays for the figures (grids, boxes) and is never serialized.
    """

    name: str
    status: str
    summary: str
    seconds: float
    figures: dict[str, Any] = field(default_factory=dict)
    counterexamples: list[Counterexample] = field(default_factory=list)
    artifacts: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"unknown check status {self.status!r}")

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "status": self.status,
            "summary": self.summary,
            "seconds": float(self.seconds),
            "figures": self.figures,
            "counterexamples": [c.to_dict() for c in self.counterexamples],
        }
