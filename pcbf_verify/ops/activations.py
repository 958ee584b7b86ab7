"""The activations of the barrier network, each defined once with all its forms side by side.

Every part of the project that evaluates, exports or bounds the network asks the same
object: torch (training, the fast evaluator, the filters' batched path), numpy (the
interval code's end-point values), CasADi (IPOPT, the CBF-QP, the export) and intervals
(the prover).  The model format defines each activation as the real function written
in ``definition``; every form computes that function to float64 rounding, and the
interval form encloses it exactly (tests/core/test_ops_parity.py holds them together).

Softplus is the smooth ``log(1 + e^s)`` everywhere.  torch's ``nn.functional.softplus``
returns ``s`` itself above ``s = 20`` (at most 2.1e-9 below), a different, discontinuous
function; it is not used anywhere.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import casadi as ca
import numpy as np
import torch

from pcbf_verify.interval import Interval, add, intersect, mul, scale, sq, sub, tanh, widen_down, widen_up

_U = 2.0**-53
_CRIT_TOL = 1e-9  # a critical point counts as inside a box unless it is this far out


def sigmoid_numpy(y: np.ndarray) -> np.ndarray:
    """1 / (1 + e^-y), written so that no exp overflows."""
    y = np.asarray(y, dtype=float)
    e = np.exp(-np.abs(y))
    return np.where(y >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


def _widen_value(v: np.ndarray, y: np.ndarray) -> Interval:
    """Enclose a float formula of a few libm calls at y: 16 ulps plus an absolute term ~ 64 u (1 + |y|)."""
    slack = 64 * _U * (1.0 + np.abs(y))
    with np.errstate(invalid="ignore", over="ignore"):
        return Interval(widen_down(v, 16, 0.0) - slack, widen_up(v, 16, 0.0) + slack)


def _monotone_enclosure(fn, Y: Interval, low: float = -np.inf, high: float = np.inf) -> Interval:
    """Enclose an increasing fn over Y from its ends, clipped to its known range [low, high]."""
    with np.errstate(all="ignore"):
        a = _widen_value(fn(Y.lo), Y.lo)
        b = _widen_value(fn(Y.hi), Y.hi)
    lo = np.where(np.isneginf(Y.lo), low, np.maximum(a.lo, low))
    hi = np.where(np.isposinf(Y.hi), high, np.minimum(b.hi, high))
    return Interval(lo, hi)


def _piecewise(Y: Interval, fn, crit_max: list[tuple[float, float]], crit_min: list[tuple[float, float]]) -> Interval:
    """Enclose fn over Y from its ends and the critical values (x_c, value) that Y may contain."""
    with np.errstate(all="ignore"):
        a = _widen_value(fn(Y.lo), Y.lo)
        b = _widen_value(fn(Y.hi), Y.hi)
    lo, hi = np.minimum(a.lo, b.lo), np.maximum(a.hi, b.hi)
    for xc, val in crit_max:
        inside = (Y.lo <= xc + _CRIT_TOL) & (Y.hi >= xc - _CRIT_TOL)
        hi = np.where(inside, np.maximum(hi, val + 1e-12), hi)
    for xc, val in crit_min:
        inside = (Y.lo <= xc + _CRIT_TOL) & (Y.hi >= xc - _CRIT_TOL)
        lo = np.where(inside, np.minimum(lo, val - 1e-12), lo)
    return Interval(lo, hi)


class Activation(ABC):
    """One smooth activation sigma: its value and derivatives in every form the project uses."""

    name: ClassVar[str]
    definition: ClassVar[str]  # the real function, as the model format states it

    # torch: differentiable values (training) and the derivative for forward-mode Jacobians
    @staticmethod
    @abstractmethod
    def torch(s: torch.Tensor) -> torch.Tensor: ...

    @staticmethod
    @abstractmethod
    def torch_derivative(s: torch.Tensor, value: torch.Tensor | None = None) -> torch.Tensor:
        """sigma'(s); ``value`` = sigma(s) when the caller has it (tanh' reads it)."""

    # numpy: plain float64
    @staticmethod
    @abstractmethod
    def numpy(s: np.ndarray) -> np.ndarray: ...

    @staticmethod
    @abstractmethod
    def numpy_derivative(s: np.ndarray) -> np.ndarray: ...

    # CasADi: an SX (or MX) expression, elementwise
    @staticmethod
    @abstractmethod
    def casadi(z): ...

    # intervals: enclosures of sigma and its first four derivatives over Y (as many as order + 1)
    @classmethod
    @abstractmethod
    def interval(cls, Y: Interval, order: int = 0) -> list[Interval]: ...

    # linear relaxations: a y + b_lo <= sigma^(order)(y) <= a y + b_hi on [lo, hi]
    @classmethod
    def linear_relaxation(cls, lo: np.ndarray, hi: np.ndarray, order: int = 0):
        """Lines (a, b_lo, b_hi) enclosing sigma (order 0) or sigma' (order 1) on [lo, hi], from the interval forms."""
        if order not in (0, 1):
            raise ValueError("linear relaxations exist for sigma and sigma' (order 0 or 1)")
        return chord_relaxation(lambda Y: cls.interval(Y, order + 1)[order:], lo, hi)


class Tanh(Activation):
    name = "tanh"
    definition = "tanh(s)"

    @staticmethod
    def torch(s):
        return torch.tanh(s)

    @staticmethod
    def torch_derivative(s, value=None):
        t = torch.tanh(s) if value is None else value
        return 1.0 - t * t

    @staticmethod
    def numpy(s):
        return np.tanh(s)

    @staticmethod
    def numpy_derivative(s):
        t = np.tanh(s)
        return 1.0 - t * t

    @staticmethod
    def casadi(z):
        return ca.tanh(z)

    @classmethod
    def interval(cls, Y: Interval, order: int = 0) -> list[Interval]:
        T = tanh(Y)
        out = [T]
        if order >= 1:
            D1 = sub(Interval(1.0), sq(T))
            out.append(Interval(np.maximum(D1.lo, 0.0), np.minimum(D1.hi, 1.0)))
        if order >= 2:
            # tanh'' = -2 t (1 - t^2), with intervals of t.
            out.append(mul(scale(T, -2.0), out[1]))
        if order >= 3:
            # the third derivative: -2 (1 - t^2)(1 - 3 t^2).
            out.append(mul(scale(out[1], -2.0), sub(Interval(1.0), scale(sq(T), 3.0))))
        if order >= 4:
            # the fourth derivative: 8 t (1 - t^2)(2 - 3 t^2).
            out.append(mul(scale(mul(T, out[1]), 8.0), sub(Interval(2.0), scale(sq(T), 3.0))))
        return out


def _sigmoid_interval(Y: Interval) -> Interval:
    """Enclosure of the logistic sigmoid (increasing, in [0, 1])."""
    return _monotone_enclosure(sigmoid_numpy, Y, 0.0, 1.0)


def _logistic_curvature(S: Interval) -> Interval:
    """Enclosure of s (1 - s) for s in S (the sigmoid's derivative), clipped to [0, 1/4]."""
    D = mul(S, sub(Interval(1.0), S))
    return Interval(np.maximum(D.lo, 0.0), np.minimum(D.hi, 0.25 + 1e-15))


class Softplus(Activation):
    name = "softplus"
    definition = "log(1 + exp(s)), computed as max(s, 0) + log1p(exp(-|s|)) (no cut-off)"

    @staticmethod
    def torch(s):
        return torch.logaddexp(s, torch.zeros_like(s))

    @staticmethod
    def torch_derivative(s, value=None):
        return torch.sigmoid(s)

    @staticmethod
    def numpy(s):
        return np.logaddexp(s, 0.0)

    @staticmethod
    def numpy_derivative(s):
        return sigmoid_numpy(s)

    @staticmethod
    def casadi(z):
        # Each branch's exp has a non-positive argument, so nothing overflows, and each branch is smooth, so the
        # AD derivatives IPOPT uses are sigma' and sigma'' everywhere (max(z, 0) + log1p(e^-|z|) gives 0 for
        # sigma'' at z = 0).  if_else_zero never multiplies the unused branch, so its inf cannot leak.
        return ca.if_else(z > 0, z + ca.log1p(ca.exp(-z)), ca.log1p(ca.exp(z)))

    @classmethod
    def interval(cls, Y: Interval, order: int = 0) -> list[Interval]:
        out = [_monotone_enclosure(lambda y: np.logaddexp(y, 0.0), Y, 0.0)]
        if order >= 1:
            S = _sigmoid_interval(Y)
            out.append(S)
            if order >= 2:
                out.append(_logistic_curvature(S))
            if order >= 3:
                # the third derivative: s (1 - s)(1 - 2 s).
                out.append(mul(out[2], sub(Interval(1.0), scale(S, 2.0))))
            if order >= 4:
                # the fourth derivative: s (1 - s)(1 - 6 s + 6 s^2).
                out.append(mul(out[2], add(sub(Interval(1.0), scale(S, 6.0)), scale(sq(S), 6.0))))
        return out


_SILU_XMIN = -1.2784645427610738  # argmin of silu (silu' = 0)
_SILU_MIN = -0.2784645427610738  # min of silu
_SILU_D_XMAX = 2.399357280515548  # argmax of silu'; argmin is its negative
_SILU_D_MAX = 1.099839320128867  # max of silu'; min of silu' is 1 - max


class SiLU(Activation):
    name = "silu"
    definition = "s / (1 + exp(-s))"

    @staticmethod
    def torch(s):
        return torch.nn.functional.silu(s)

    @staticmethod
    def torch_derivative(s, value=None):
        sig = torch.sigmoid(s)
        return sig * (1.0 + s * (1.0 - sig))

    @staticmethod
    def numpy(s):
        return s * sigmoid_numpy(s)

    @staticmethod
    def numpy_derivative(s):
        sig = sigmoid_numpy(s)
        return sig * (1.0 + s * (1.0 - sig))

    @staticmethod
    def casadi(z):
        # sigmoid(z) = exp(-softplus(-z)): finite everywhere with its derivatives, and accurate to a few ulps
        # where (1 + tanh(z/2))/2 cancels to 0 (z < -40) and z/(1 + e^-z) overflows (z < -709).
        return z * ca.exp(-Softplus.casadi(-z))

    @classmethod
    def interval(cls, Y: Interval, order: int = 0) -> list[Interval]:
        out = [_piecewise(Y, cls.numpy, [], [(_SILU_XMIN, _SILU_MIN)])]
        if order >= 1:
            out.append(_piecewise(Y, cls.numpy_derivative, [(_SILU_D_XMAX, _SILU_D_MAX)],
                                  [(-_SILU_D_XMAX, 1.0 - _SILU_D_MAX)]))
        if order >= 2:
            # silu'' = s (1 - s) (2 + y (1 - 2 s)), with intervals of s and y.
            S = _sigmoid_interval(Y)
            one = Interval(1.0)
            out.append(mul(_logistic_curvature(S), Interval(2.0) + mul(Y, sub(one, scale(S, 2.0)))))
        if order >= 3:
            # the third derivative: P (3 Q + y Q^2 - 2 y P) with P = s (1 - s), Q = 1 - 2 s.
            S = _sigmoid_interval(Y)
            P, Q = _logistic_curvature(S), sub(Interval(1.0), scale(S, 2.0))
            out.append(mul(P, sub(add(scale(Q, 3.0), mul(Y, sq(Q))), scale(mul(Y, P), 2.0))))
        if order >= 4:
            # the fourth derivative: P (4 Q^2 + y Q^3 - 8 y P Q - 8 P).
            S = _sigmoid_interval(Y)
            P, Q = _logistic_curvature(S), sub(Interval(1.0), scale(S, 2.0))
            inner = sub(add(scale(sq(Q), 4.0), mul(Y, mul(sq(Q), Q))), scale(add(mul(mul(Y, P), Q), P), 8.0))
            out.append(mul(P, inner))
        return out


ACTIVATIONS: dict[str, type[Activation]] = {a.name: a for a in (Tanh, Softplus, SiLU)}


def get_activation(name: str) -> type[Activation]:
    """The activation of that name; ValueError naming the known ones otherwise."""
    try:
        return ACTIVATIONS[name]
    except (KeyError, TypeError):
        raise ValueError(f"activation {name!r} is not smooth or not known; use one of {sorted(ACTIVATIONS)}") from None


# ---------------------------------------------------------------- linear relaxations

RELAX_PIECES = 4  # sub-intervals on which the offsets of a relaxation are enclosed


def chord_relaxation(enclose, lo: np.ndarray, hi: np.ndarray, pieces: int = RELAX_PIECES):
    """Parallel lines  a y + b_lo <= psi(y) <= a y + b_hi  for every real y in [lo, hi] (elementwise).

    ``enclose(Y)`` returns interval enclosures (psi(Y), psi'(Y)).  The slope a is the float
    chord slope (any float would do: nothing is claimed of it); the offsets are rigorous
    for that exact a: phi = psi - a y is enclosed on ``pieces`` sub-intervals of [lo, hi]
    by its natural form intersected with its mean-value form, every operation rounded
    outward.  Where [lo, hi] is not finite, a = 0 and the offsets enclose psi itself.
    Returns (a, b_lo, b_hi) as float arrays of the shape of lo.
    """
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    with np.errstate(all="ignore"):
        finite = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(hi - lo)
        ends = enclose(Interval(np.stack([lo, hi])))[0]
        vl, vh = 0.5 * (ends.lo[0] + ends.hi[0]), 0.5 * (ends.lo[1] + ends.hi[1])
        slope = (vh - vl) / (hi - lo)
        centre = enclose(Interval(0.5 * lo + 0.5 * hi))[1]
        slope = np.where(hi > lo, slope, 0.5 * (centre.lo + centre.hi))
    a = np.where(finite & np.isfinite(slope), slope, 0.0)
    whole = enclose(Interval(lo, hi))[0]
    safe_lo, safe_hi = np.where(finite, lo, 0.0), np.where(finite, hi, 0.0)
    t = np.linspace(0.0, 1.0, pieces + 1)
    edges = safe_lo[..., None] + (safe_hi - safe_lo)[..., None] * t
    edges[..., 0], edges[..., -1] = safe_lo, safe_hi
    edges = np.maximum.accumulate(np.minimum(edges, safe_hi[..., None]), axis=-1)  # covers [lo, hi]
    Y = Interval(edges[..., :-1], edges[..., 1:])
    m = np.minimum(np.maximum(0.5 * (Y.lo + Y.hi), Y.lo), Y.hi)
    A = Interval(a[..., None])
    value, deriv = enclose(Y)
    natural = sub(value, mul(A, Y))
    M = Interval(m)
    phi_m = sub(enclose(M)[0], mul(A, M))
    mean_value = add(phi_m, mul(sub(deriv, A), sub(Y, M)))
    phi = intersect(natural, mean_value)
    b_lo = np.where(finite, np.min(phi.lo, axis=-1), whole.lo)
    b_hi = np.where(finite, np.max(phi.hi, axis=-1), whole.hi)
    # The whole-interval enclosure with slope 0 is an alternative relaxation: use it where it is tighter.
    loose = ~finite | ~((b_hi - b_lo) <= (whole.hi - whole.lo))
    a = np.where(loose, 0.0, a)
    return a, np.where(loose, whole.lo, b_lo), np.where(loose, whole.hi, b_hi)
