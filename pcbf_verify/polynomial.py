"""Polynomial barriers (the SOS kind) and the polynomial form of a system's expressions.

A polynomial barrier is b(x) = sum_k c_k prod_j z_j(x)^(e_kj) over features z of the state:
``(x_i - center_i) / scale_i`` for a plain state, ``sin x_i, cos x_i`` for a state that the
system uses only inside sin and cos (the trigonometric substitution s = sin, c = cos with
s^2 + c^2 = 1: exact, no remainder to bound).  The coefficients are float64 and are used
as stored: the CasADi expression below is the function the prover bounds and the filters run.

``polynomial_form`` walks a CasADi expression with the project's one walker
(pcbf_verify.graph) and returns it as polynomials in those features, or raises
``NotPolynomial`` naming the operation that is not (exp, log, tanh, an angle outside
sin/cos, ...).  The SOS synthesis (learner/sos.py) builds its program from these forms.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from pcbf_verify.barrier import Alpha, AnalyticBarrier
from pcbf_verify.graph import Program
from pcbf_verify.systems.base import ControlAffineSystem

Poly = dict  # {exponent tuple: float coefficient}, over the features of a FeatureMap
MAX_DEGREE = 40  # of a stored polynomial; far above what SOS programs of this size reach
MAX_TERMS = 100_000


class NotPolynomial(ValueError):
    """An expression that is not a polynomial in the features (the message names the operation)."""


# Polynomial arithmetic on dicts ---------------------------------------------------------------

def p_const(value: float, nvar: int) -> Poly:
    return {(0,) * nvar: float(value)} if value != 0 else {}


def p_var(j: int, nvar: int, scale: float = 1.0, offset: float = 0.0) -> Poly:
    """offset + scale * z_j."""
    e = [0] * nvar
    e[j] = 1
    out = {tuple(e): float(scale)}
    if offset != 0:
        out[(0,) * nvar] = float(offset)
    return out


def p_add(a: Poly, b: Poly, sign: float = 1.0) -> Poly:
    out = dict(a)
    for e, c in b.items():
        v = out.get(e, 0.0) + sign * c
        if v == 0:
            out.pop(e, None)
        else:
            out[e] = v
    return out


def p_scale(a: Poly, s: float) -> Poly:
    return {e: c * s for e, c in a.items() if c * s != 0}


def p_mul(a: Poly, b: Poly) -> Poly:
    out: Poly = {}
    for ea, ca_ in a.items():
        for eb, cb in b.items():
            e = tuple(i + j for i, j in zip(ea, eb))
            out[e] = out.get(e, 0.0) + ca_ * cb
    return {e: c for e, c in out.items() if c != 0}


def p_degree(a: Poly) -> int:
    return max((sum(e) for e in a), default=0)


# Features -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FeatureMap:
    """Per state: plain ((x - center) / scale) or trigonometric (sin x, cos x)."""

    trig: tuple[bool, ...]
    center: tuple[float, ...]
    scale: tuple[float, ...]

    @classmethod
    def for_system(cls, system: ControlAffineSystem, trig) -> FeatureMap:
        return cls(tuple(bool(t) for t in trig), tuple(float(v) for v in (system.hi + system.lo) / 2),
                   tuple(float(v) for v in (system.hi - system.lo) / 2))

    @property
    def count(self) -> int:
        return sum(2 if t else 1 for t in self.trig)

    def index(self, i: int) -> int:
        """The first feature of state i."""
        return sum(2 if t else 1 for t in self.trig[:i])

    def names(self, state_names) -> list[str]:
        out = []
        for name, t in zip(state_names, self.trig):
            out += [f"sin({name})", f"cos({name})"] if t else [f"({name}-c)/s"]
        return out

    def ideal(self) -> list[Poly]:
        """s^2 + c^2 - 1 for every trigonometric state (zero on every feature point of a state)."""
        out = []
        for i, t in enumerate(self.trig):
            if t:
                j = self.index(i)
                out.append(p_add(p_add(p_mul(p_var(j, self.count), p_var(j, self.count)),
                                       p_mul(p_var(j + 1, self.count), p_var(j + 1, self.count))), p_const(-1.0, self.count)))
        return out

    def numpy(self, x: np.ndarray) -> np.ndarray:
        cols = []
        for i, t in enumerate(self.trig):
            if t:
                cols += [np.sin(x[:, i]), np.cos(x[:, i])]
            else:
                cols.append((x[:, i] - self.center[i]) / self.scale[i])
        return np.stack(cols, axis=1)

    def casadi(self, x) -> list:
        cols = []
        for i, t in enumerate(self.trig):
            cols += [ca.sin(x[i]), ca.cos(x[i])] if t else [(x[i] - self.center[i]) / self.scale[i]]
        return cols

    def state_poly(self, i: int) -> Poly:
        """x_i as a polynomial in the features (plain states only)."""
        if self.trig[i]:
            raise NotPolynomial(f"state {i} is used inside sin/cos and also outside")
        return p_var(self.index(i), self.count, self.scale[i], self.center[i])


# The walker backend ---------------------------------------------------------------------------

@dataclass(frozen=True)
class _State:
    """An input of the walk before it is used: x_i itself (sin/cos of it become features)."""

    i: int


class _TrigScan:
    """Finds the states that occur as arguments of sin or cos."""

    def __init__(self):
        self.trig: set[int] = set()

    def const(self, value, batch):
        return None

    def unary(self, name, a):
        if name in ("sin", "cos") and isinstance(a, _State):
            self.trig.add(a.i)
        return a if name == "assign" else None

    def binary(self, name, a, b, b_const):
        return None


class _PolyBackend:
    """Values are polynomials in the features; anything else raises NotPolynomial naming the op."""

    def __init__(self, fmap: FeatureMap, names, what: str):
        self.fmap, self.names, self.what = fmap, names, what

    def _poly(self, a) -> Poly:
        if isinstance(a, _State):
            if self.fmap.trig[a.i]:
                raise NotPolynomial(f"{self.what} uses {self.names[a.i]} outside sin/cos as well as inside")
            return self.fmap.state_poly(a.i)
        return a

    def const(self, value, batch):
        return p_const(value, self.fmap.count)

    def unary(self, name, a):
        if name in ("sin", "cos") and isinstance(a, _State) and self.fmap.trig[a.i]:
            return p_var(self.fmap.index(a.i) + (0 if name == "sin" else 1), self.fmap.count)
        if name == "assign":
            return a
        p = self._poly(a)
        if name == "neg":
            return p_scale(p, -1.0)
        if name == "sq":
            return p_mul(p, p)
        if name == "twice":
            return p_scale(p, 2.0)
        if name in ("sin", "cos"):
            raise NotPolynomial(f"{self.what} uses {name} of an expression other than a single state")
        raise NotPolynomial(f"{self.what} uses the operation '{name}'")

    def binary(self, name, a, b, b_const):
        pa, pb = self._poly(a), self._poly(b)
        if name == "add":
            return p_add(pa, pb)
        if name == "sub":
            return p_add(pa, pb, -1.0)
        if name == "mul":
            return p_mul(pa, pb)
        constant = p_degree(pb) == 0 and all(e == (0,) * self.fmap.count for e in pb)
        value = pb.get((0,) * self.fmap.count, 0.0) if constant else None
        if name == "div" and constant and value != 0:
            return p_scale(pa, 1.0 / value)
        if name in ("pow", "constpow") and constant and float(value).is_integer() and 0 <= value <= MAX_DEGREE:
            out = p_const(1.0, self.fmap.count)
            for _ in range(int(value)):
                out = p_mul(out, pa)
            return out
        raise NotPolynomial(f"{self.what} uses the operation '{name}' with a non-constant or non-integer argument"
                            if name in ("div", "pow", "constpow") else f"{self.what} uses the operation '{name}'")


def _walk(backend, system: ControlAffineSystem, expressions: list) -> list:
    fn = ca.Function("poly", [system.x], [ca.densify(e) for e in expressions])
    program = Program(fn)
    return program.run(backend, [[_State(i) for i in range(system.n)]], 1)


def trig_states(system: ControlAffineSystem, expressions: list) -> tuple[bool, ...]:
    """Which states occur as the argument of sin or cos in the expressions."""
    scan = _TrigScan()
    _walk(scan, system, expressions)
    return tuple(i in scan.trig for i in range(system.n))


def polynomial_form(system: ControlAffineSystem, expression, fmap: FeatureMap, what: str) -> list[Poly]:
    """The entries of ``expression`` (column-major) as polynomials in the features, or NotPolynomial."""
    backend = _PolyBackend(fmap, system.state_names, what)
    try:
        out = _walk(backend, system, [expression])[0]
    except NotPolynomial:
        raise
    except Exception as exc:  # an op the walker has no name for
        raise NotPolynomial(f"{what}: {exc}") from None
    return [backend._poly(p) for p in out]


# The barrier ----------------------------------------------------------------------------------

def _power(z, e: int):
    if e == 0:
        return 1
    if e == 1:
        return z
    half = _power(z, e // 2)
    square = half * half  # CasADi records this as sq(half): the interval walker bounds it as a square
    return square * z if e % 2 else square


def polynomial_casadi(fmap: FeatureMap, exponents: np.ndarray, coefficients: np.ndarray, x):
    """sum_k c_k prod_j z_j^e_kj as a CasADi expression of the state x."""
    z = fmap.casadi(x)
    expr = ca.SX(0)
    for e, c in zip(exponents, coefficients):
        term = ca.SX(float(c))
        for j, k in enumerate(e):
            if k:
                term = term * _power(z[j], int(k))
        expr = expr + term
    return expr


class PolynomialBarrier(AnalyticBarrier):
    """b(x) = sum_k c_k prod_j z_j(x)^e_kj, from SOS synthesis; certified by the same checks as any barrier.

    Its set {b >= 0} is not below h by construction: the certificate proves {b >= 0} in X inside
    {h >= 0} (``claims_inside_s``, certify/containment.py) before it says anything about S.
    """

    kind = "polynomial"
    claims_inside_s = True

    def __init__(self, system: ControlAffineSystem, fmap: FeatureMap, exponents, coefficients,
                 alpha: Alpha | None = None):
        exponents = np.asarray(exponents, dtype=np.int64)
        coefficients = np.asarray(coefficients, dtype=np.float64)
        if len(fmap.trig) != system.n:
            raise ValueError(f"the feature map has {len(fmap.trig)} states, the system {system.n}")
        if exponents.ndim != 2 or exponents.shape[1] != fmap.count or coefficients.shape != (exponents.shape[0],):
            raise ValueError(f"exponents must be (terms, {fmap.count}) and coefficients (terms,)")
        if not 0 < len(coefficients) <= MAX_TERMS:
            raise ValueError(f"a polynomial barrier needs 1..{MAX_TERMS} terms")
        if np.any(exponents < 0) or np.any(exponents.sum(axis=1) > MAX_DEGREE):
            raise ValueError(f"exponents must be >= 0 with total degree <= {MAX_DEGREE}")
        if len({tuple(e) for e in exponents.tolist()}) != len(exponents):
            raise ValueError("exponents repeat a monomial")
        if not np.all(np.isfinite(coefficients)):
            raise ValueError("coefficients must be finite")
        self.fmap = fmap
        self.exponents = exponents
        self.coefficients = coefficients
        super().__init__(system, polynomial_casadi(fmap, exponents, coefficients, system.x), alpha, name="polynomial")

    @property
    def degree(self) -> int:
        return int(self.exponents.sum(axis=1).max())

    def poly(self) -> Poly:
        return {tuple(int(v) for v in e): float(c) for e, c in zip(self.exponents, self.coefficients)}

    def architecture(self) -> dict:
        return {"features": self.fmap.names(self.system.state_names), "trig": list(self.fmap.trig),
                "degree": self.degree, "terms": int(len(self.coefficients))}
