"""What every safety filter returns, and the pass-through filter used as the unsafe baseline."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pcbf_verify.errors import InputError


class FilterInputError(InputError, ValueError):
    """Bad arguments to a filter or a simulation: one line for the CLI (InputError), a ValueError for Python callers."""

# Modes a filter reports per state (strings so they read well in tables):
#   nominal     u_des passed unchanged (clipped to U if it was outside)
#   active      the safety constraint changed u_des
#   backup      a backup controller took over (basic / HJ filters)
#   outside     the state is outside the certified set; the input is the recovery input
#   infeasible  no input in U meets the constraint; the best vertex of U is applied
#   fallback    the predictive filter's solver failed; the fallback input is applied
MODES = ("nominal", "active", "backup", "outside", "infeasible", "fallback")


@dataclass
class FilterResult:
    """Batch result of one filter call: inputs, certificate value, flags and timings, one row per state."""

    u: np.ndarray  # (N, m) input applied
    h_theta: np.ndarray  # (N,) value of the filter's safety function at the state
    feasible: np.ndarray  # (N,) bool: inside the certified set and the constraint could be met
    solve_time: np.ndarray  # (N,) seconds spent on each state
    active: np.ndarray  # (N,) bool: the filter changed u_des
    mode: np.ndarray  # (N,) str, one of MODES

    def __len__(self) -> int:
        return len(self.u)

    def counts(self) -> dict[str, int]:
        """Return how many states were in each mode."""
        return {m: int(np.sum(self.mode == m)) for m in MODES if np.any(self.mode == m)}


def as_batch(x: np.ndarray, u_des: np.ndarray, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Return x (N, n) and u_des (N, m) as float arrays, broadcasting one u_des over the batch."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[None, :]
    if x.shape[1] != n:
        raise FilterInputError(f"states must have {n} columns, got shape {x.shape}")
    u_des = np.asarray(u_des, dtype=float)
    if u_des.ndim <= 1:
        u_des = np.broadcast_to(u_des.reshape(1, -1) if u_des.size else u_des, (len(x), m))
    if u_des.shape != (len(x), m):
        raise FilterInputError(f"u_des must have shape ({len(x)}, {m}), got {u_des.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u_des))):
        raise FilterInputError("states and desired inputs must be finite")
    return x, np.array(u_des, dtype=float)


def clip_to_box(system, u: np.ndarray) -> np.ndarray:
    """Return u saturated to U when U is a box (a polytope is left to the caller)."""
    if system.inputs.is_box:
        return np.clip(u, system.inputs.lo, system.inputs.hi)
    return u


class Unfiltered:
    """The desired input, saturated to U as an actuator would: the baseline that shows S is left."""

    name = "unfiltered"

    def __init__(self, system, safety=None):
        self.system = system
        self.safety = safety  # optional barrier, only to report h_theta

    def __call__(self, x: np.ndarray, u_des: np.ndarray, t: float = 0.0) -> FilterResult:
        start = time.perf_counter()
        x, u_des = as_batch(x, u_des, self.system.n, self.system.m)
        u = clip_to_box(self.system, u_des)
        h = self.safety.h(x) if self.safety is not None else self.system.h_values(x)
        per = (time.perf_counter() - start) / max(len(x), 1)
        return FilterResult(
            u=u,
            h_theta=h,
            feasible=h >= 0,
            solve_time=np.full(len(x), per),
            active=np.zeros(len(x), dtype=bool),
            mode=np.full(len(x), "nominal", dtype=object),
        )
