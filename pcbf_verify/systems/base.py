"""The control-affine system, written once in CasADi symbols, and what derives from it."""

from __future__ import annotations

import hashlib
import itertools
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import casadi as ca
import numpy as np

from pcbf_verify.graph import Program, evaluate_numpy


@dataclass(frozen=True)
class InputPolytope:
    """The input set U = {u : A u <= b}, with its vertices enumerated once."""

    A: np.ndarray
    b: np.ndarray
    vertices: np.ndarray  # (k, m)
    lo: np.ndarray | None = None  # set when U is a box
    hi: np.ndarray | None = None

    @classmethod
    def box(cls, lo, hi) -> "InputPolytope":
        lo = np.atleast_1d(np.asarray(lo, dtype=float))
        hi = np.atleast_1d(np.asarray(hi, dtype=float))
        if lo.shape != hi.shape or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo >= hi):
            raise ValueError("input box needs finite lo < hi componentwise")
        m = lo.size
        vertices = np.array(list(itertools.product(*zip(lo, hi))), dtype=float)
        A = np.vstack([np.eye(m), -np.eye(m)])
        b = np.concatenate([hi, -lo])
        return cls(A=A, b=b, vertices=vertices, lo=lo, hi=hi)

    @classmethod
    def from_halfspaces(cls, A, b, tol: float = 1e-9) -> "InputPolytope":
        """Enumerate the vertices of a bounded polytope {A u <= b}."""
        A = np.atleast_2d(np.asarray(A, dtype=float))
        b = np.asarray(b, dtype=float).ravel()
        k, m = A.shape
        if b.size != k:
            raise ValueError("A and b disagree in the number of constraints")
        found: list[np.ndarray] = []
        for rows in itertools.combinations(range(k), m):
            sub = A[list(rows)]
            if abs(np.linalg.det(sub)) < 1e-12:
                continue
            u = np.linalg.solve(sub, b[list(rows)])
            if np.all(A @ u <= b + tol) and not any(np.allclose(u, v, atol=1e-9) for v in found):
                found.append(u)
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("input polytope A u <= b needs finite A and b")
        if len(found) < m + 1:
            raise ValueError("input polytope is empty, lower-dimensional or unbounded")
        vertices = np.array(found)
        # Bounded iff no direction d != 0 has A d <= 0.  Vertices alone cannot tell: an
        # unbounded set can have m + 1 vertices, and its sup over u is not a vertex max.
        if np.linalg.matrix_rank(A) < m or not _recession_cone_trivial(A):
            raise ValueError("input polytope is unbounded")
        return cls(A=A, b=b, vertices=vertices)

    @property
    def dim(self) -> int:
        return self.vertices.shape[1]

    @property
    def is_box(self) -> bool:
        return self.lo is not None

    def max_linear(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For rows a (N, m) return max_u a·u over U and a maximizing vertex (N, m)."""
        values = a @ self.vertices.T
        best = np.argmax(values, axis=1)
        return values[np.arange(len(a)), best], self.vertices[best]

    def contains(self, u: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        u = np.atleast_2d(u)
        return np.all(u @ self.A.T <= self.b + tol, axis=1)


def _recession_cone_trivial(A: np.ndarray) -> bool:
    """Return True when {d : A d <= 0} = {0}, i.e. {A u <= b} is bounded (one LP per +-e_i)."""
    from scipy.optimize import linprog

    m = A.shape[1]
    for i in range(m):
        for sign in (1.0, -1.0):
            cost = np.zeros(m)
            cost[i] = -sign  # maximize sign * d_i over the cone, capped at 1
            res = linprog(cost, A_ub=A, b_ub=np.zeros(len(A)), bounds=[(-1.0, 1.0)] * m, method="highs")
            if res.status != 0 or -res.fun > 1e-9:
                return False
    return True


def _check_sharpness(sharpness: float) -> float:
    """Return the sharpness as a float; a value <= 0 would turn the soft-min into a soft-max."""
    k = float(sharpness)
    if not (np.isfinite(k) and k > 0):
        raise ValueError(f"sharpness must be a finite number > 0, got {sharpness!r}")
    return k


def soft_min(terms: list, sharpness: float) -> ca.SX:
    """Smooth under-approximation of min(terms): -log(sum exp(-k t))/k <= min(t).

    The log-sum-exp of k*(-t) is at least its largest entry, so the soft-min never
    exceeds the true minimum and {soft_min >= 0} lies inside {min >= 0}.
    """
    sharpness = _check_sharpness(sharpness)
    stacked = ca.vertcat(*terms)
    return -ca.log(ca.sum1(ca.exp(-sharpness * stacked))) / sharpness


def soft_max(terms: list, sharpness: float) -> ca.SX:
    """Smooth under-approximation of max(terms): (log sum exp(k t) - log N)/k <= max(t).

    Used for unions (an obstacle's outside); the shift by log(N)/k keeps it below the max.
    """
    sharpness = _check_sharpness(sharpness)
    stacked = ca.vertcat(*terms)
    return (ca.log(ca.sum1(ca.exp(sharpness * stacked))) - np.log(stacked.numel())) / sharpness


def box_constraints(x: ca.SX, lo, hi, indices) -> list:
    """The two faces of each box coordinate as constraints >= 0, normalized by the half-width."""
    terms = []
    for i, a, b in zip(indices, lo, hi):
        if not (np.isfinite(a) and np.isfinite(b) and a < b):
            # lo >= hi would flip the normalization and put {h >= 0} outside the box.
            raise ValueError(f"box constraint on x[{i}] needs finite lo < hi, got [{a}, {b}]")
        r = (b - a) / 2.0
        terms.append((x[i] - a) / r)  # >= 0 above the lower face
        terms.append((b - x[i]) / r)  # >= 0 below the upper face
    return terms


@dataclass(frozen=True)
class ControlAffineSystem:
    """x' = f(x) + g(x) u, safe set {h >= 0}, state box X, input polytope U.

    f, g and h are CasADi SX expressions of the symbol ``x``.  Everything else is
    derived: batched numeric evaluation, Lie derivatives, the fingerprint.
    """

    name: str
    x: ca.SX
    f: ca.SX
    g: ca.SX
    h: ca.SX
    state_lo: tuple
    state_hi: tuple
    inputs: InputPolytope
    state_names: tuple
    input_names: tuple
    params: dict = field(default_factory=dict)
    periodic: tuple = ()
    safe_set: str = ""
    true_safe: Callable[[np.ndarray], np.ndarray] | None = None
    kernel: Callable[[np.ndarray], np.ndarray] | None = None
    kernel_area: float | None = None
    kernel_description: str = ""
    reference: str = ""
    notes: str = ""
    safe_box: tuple | None = None  # (lo, hi) of a box that contains {h >= 0}, for rejection sampling

    def __post_init__(self):
        n = self.x.numel()
        if self.x.shape != (n, 1) or not self.x.is_symbolic():
            raise ValueError("x must be an SX column of symbols")
        if self.f.shape != (n, 1):
            raise ValueError(f"f must be {n}x1, got {self.f.shape}")
        m = self.inputs.dim
        if self.g.shape != (n, m):
            raise ValueError(f"g must be {n}x{m}, got {self.g.shape}")
        if self.h.shape != (1, 1):
            raise ValueError("h must be a scalar expression")
        if len(self.state_lo) != n or len(self.state_hi) != n:
            raise ValueError("state box must have one bound per state")
        if not all(np.isfinite(a) and np.isfinite(b) and a < b for a, b in zip(self.state_lo, self.state_hi)):
            raise ValueError("state box needs finite lo < hi")
        if len(self.state_names) != n or len(self.input_names) != m:
            raise ValueError("one name per state and per input")
        if not self.periodic:
            object.__setattr__(self, "periodic", (False,) * n)
        if len(self.periodic) != n:
            raise ValueError("periodic needs one flag per state")
        for i, p in enumerate(self.periodic):
            # The edge rule is skipped along periodic states, which is sound only if X
            # spans exactly one turn there (its two faces are the same points).
            if p and abs((self.state_hi[i] - self.state_lo[i]) - 2 * np.pi) > 1e-9:
                raise ValueError(f"periodic state {i} needs a box of width 2 pi, got [{self.state_lo[i]}, {self.state_hi[i]}]")
        object.__setattr__(self, "state_lo", tuple(float(v) for v in self.state_lo))
        object.__setattr__(self, "state_hi", tuple(float(v) for v in self.state_hi))
        if not self.reference:
            object.__setattr__(self, "reference", self.name)

    @property
    def n(self) -> int:
        return self.x.numel()

    @property
    def m(self) -> int:
        return self.inputs.dim

    @property
    def lo(self) -> np.ndarray:
        return np.array(self.state_lo)

    @property
    def hi(self) -> np.ndarray:
        return np.array(self.state_hi)

    @cached_property
    def grad_h(self) -> ca.SX:
        return ca.densify(ca.gradient(self.h, self.x))

    @cached_property
    def function(self) -> ca.Function:
        """CasADi function x -> (f, g, h, grad h), all dense."""
        return ca.Function(
            f"{self.name}_fgh",
            [self.x],
            [ca.densify(self.f), ca.densify(self.g), ca.densify(self.h), self.grad_h],
            ["x"],
            ["f", "g", "h", "grad_h"],
        )

    @cached_property
    def program(self) -> Program:
        return Program(self.function)

    def evaluate(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Batched float64 evaluation: f (N,n), g (N,n,m), h (N,), grad_h (N,n)."""
        x = np.asarray(x, dtype=float).reshape(-1, self.n)
        f, g, h, gh = evaluate_numpy(self.program, x)
        return {"f": f[:, :, 0], "g": g, "h": h[:, 0, 0], "grad_h": gh[:, :, 0]}

    def h_values(self, x: np.ndarray) -> np.ndarray:
        return self.evaluate(x)["h"]

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x' = f + g u for batches x (N,n), u (N,m)."""
        ev = self.evaluate(x)
        u = np.asarray(u, dtype=float).reshape(len(ev["f"]), self.m)
        return ev["f"] + np.einsum("nij,nj->ni", ev["g"], u)

    def in_true_safe_set(self, x: np.ndarray) -> np.ndarray:
        """Indicator of the true safe set (the box or union the user wrote), else {h >= 0}."""
        if self.true_safe is not None:
            return np.asarray(self.true_safe(np.atleast_2d(x)), dtype=bool)
        return self.h_values(x) >= 0

    def in_kernel(self, x: np.ndarray) -> np.ndarray | None:
        return None if self.kernel is None else np.asarray(self.kernel(np.atleast_2d(x)), dtype=bool)

    @cached_property
    def fingerprint(self) -> str:
        """sha256 over the exact algorithm of f, g, h, the boxes, the vertices and the parameters."""
        digest = hashlib.sha256()
        fn = self.function
        for k in range(fn.n_instructions()):
            digest.update(
                repr(
                    (
                        fn.instruction_id(k),
                        tuple(fn.instruction_input(k)),
                        tuple(fn.instruction_output(k)),
                        float(fn.instruction_constant(k)).hex() if fn.instruction_id(k) == ca.OP_CONST else "",
                    )
                ).encode()
            )
        digest.update(repr((self.state_lo, self.state_hi, self.periodic)).encode())
        digest.update(np.ascontiguousarray(self.inputs.vertices).tobytes())
        digest.update(repr(sorted((k, repr(v)) for k, v in self.params.items())).encode())
        return digest.hexdigest()

    def sample_box(self, rng: np.random.Generator, count: int, lo=None, hi=None) -> np.ndarray:
        lo = self.lo if lo is None else lo
        hi = self.hi if hi is None else hi
        return lo + (hi - lo) * rng.random((count, self.n))

    def safe_set_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """A box that contains {h >= 0}, used to sample S by rejection: ``safe_box`` or X."""
        if self.safe_box is None:
            return self.lo, self.hi
        return np.asarray(self.safe_box[0], dtype=float), np.asarray(self.safe_box[1], dtype=float)
