"""The control-affine system, written once in CasADi symbols, and what derives from it.

Its parts live beside it: the input polytope (``polytope.py``), the smooth set helpers (``sets.py``) and the
periodicity proof (``periodic.py``); they are imported here so ``systems.base`` keeps offering them.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import casadi as ca
import numpy as np

from pcbf_verify.errors import InputError
from pcbf_verify.graph import Program, evaluate_numpy
from pcbf_verify.systems.periodic import not_periodic_in
from pcbf_verify.systems.polytope import InputPolytope
from pcbf_verify.systems.sets import box_constraints, soft_max, soft_min

__all__ = ["ControlAffineSystem", "InputPolytope", "box_constraints", "soft_max", "soft_min"]


def casadi_name(name: str, suffix: str) -> str:
    """A CasADi function name made from a system's name: any run of characters CasADi refuses becomes one "_".

    CasADi takes a letter followed by letters, digits and single underscores; a user's system may be called
    "my-car 2" (measured: "Function name is not valid").  Names that are valid already stay as they are.
    """
    base = re.sub(r"[^A-Za-z0-9]+", "_", str(name)).strip("_")
    if not base or not base[0].isalpha():
        base = f"system_{base}".rstrip("_")
    return f"{base}_{suffix}"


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
    # States C must contain: boxes (lo, hi) of X, lo <= hi (a bound may be equal: a box of lower dimension, a point).
    # Training keeps them inside C and pcbf-certify proves they are, or the verdict is vacuous (docs/systems.md).
    required: tuple = ()

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip() or not self.name.isprintable():
            raise ValueError(f"name must be a non-empty string on one line (reports and file names use it), got {self.name!r}")
        if not isinstance(self.x, ca.SX):
            raise ValueError(f"x must be an SX column of symbols (ca.SX.sym('x', n)), got {type(self.x).__name__}")
        n = self.x.numel()
        if self.x.shape != (n, 1) or not self.x.is_symbolic() or n < 1:
            raise ValueError("x must be an SX column of at least one symbol")
        if self.f.shape != (n, 1):
            raise ValueError(f"f must be {n}x1, got {self.f.shape}")
        m = self.inputs.dim
        if self.g.shape != (n, m):
            raise ValueError(f"g must be {n}x{m}, got {self.g.shape}")
        if self.h.shape != (1, 1):
            raise ValueError("h must be a scalar expression")
        if len(self.state_lo) != n or len(self.state_hi) != n:
            raise ValueError("state box must have one bound per state")
        if not all(np.isfinite(a) and np.isfinite(b) and a < b and np.isfinite(b - a)
                   for a, b in zip(self.state_lo, self.state_hi)):
            raise ValueError("state box needs finite lo < hi (and a finite width hi - lo)")
        if len(self.state_names) != n or len(self.input_names) != m:
            raise ValueError("one name per state and per input")
        if not all(isinstance(s, str) and s.strip() and s.isprintable() for s in (*self.state_names, *self.input_names)):
            raise ValueError("state and input names must be non-empty strings on one line, got "
                             f"{tuple(self.state_names)!r} and {tuple(self.input_names)!r}")
        self._check_optional_parts(n)
        if not self.periodic:
            object.__setattr__(self, "periodic", (False,) * n)
        if len(self.periodic) != n:
            raise ValueError("periodic needs one flag per state")
        for i, p in enumerate(self.periodic):
            # The edge rule is skipped along periodic states, which is sound only if X
            # spans exactly one turn there (its two faces are the same points).
            if p and abs((self.state_hi[i] - self.state_lo[i]) - 2 * np.pi) > 1e-9:
                raise ValueError(f"periodic state {i} needs a box of width 2 pi, got [{self.state_lo[i]}, {self.state_hi[i]}]")
        for i, p in enumerate(self.periodic):
            if p:
                self._check_periodic(i)
        object.__setattr__(self, "state_lo", tuple(float(v) for v in self.state_lo))
        object.__setattr__(self, "state_hi", tuple(float(v) for v in self.state_hi))
        if not self.reference:
            object.__setattr__(self, "reference", self.name)

    def _check_optional_parts(self, n: int) -> None:
        """safe_box: a finite box (lo < hi) with one bound per state; indicators callable; kernel_area finite > 0."""
        if self.safe_box is not None:
            try:
                lo, hi = (np.asarray(b, dtype=float) for b in self.safe_box)
            except (TypeError, ValueError):
                raise ValueError(f"safe_box must be (lo, hi) with {n} numbers each, got {self.safe_box!r}") from None
            if lo.shape != (n,) or hi.shape != (n,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()
                                                            and (lo < hi).all()):
                raise ValueError(f"safe_box must be (lo, hi) with {n} finite numbers each and lo < hi, "
                                 f"got {self.safe_box!r}")
        object.__setattr__(self, "required", self._checked_required(n))
        for what in ("true_safe", "kernel"):
            if getattr(self, what) is not None and not callable(getattr(self, what)):
                raise ValueError(f"{what} must be a function of points (N, n) -> bool (N,), got "
                                 f"{type(getattr(self, what)).__name__}")
        if self.kernel_area is not None and (isinstance(self.kernel_area, bool) or not isinstance(
                self.kernel_area, (int, float, np.number)) or not (np.isfinite(self.kernel_area) and self.kernel_area > 0)):
            raise ValueError(f"kernel_area must be a finite number > 0, got {self.kernel_area!r}")

    def _checked_required(self, n: int) -> tuple:
        """``required`` as a tuple of (lo, hi) float tuples, each a box of X with lo <= hi, or ValueError."""
        what = f"required must be a sequence of boxes (lo, hi) with {n} numbers each and lo <= hi inside X"
        try:
            boxes = [tuple(np.asarray(b, dtype=float) for b in box) for box in self.required]
        except (TypeError, ValueError):
            raise ValueError(f"{what}, got {self.required!r}") from None
        out = []
        for box in boxes:
            if len(box) != 2 or box[0].shape != (n,) or box[1].shape != (n,):
                raise ValueError(f"{what}, got {self.required!r}")
            lo, hi = box
            if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo <= hi).all()):
                raise ValueError(f"{what}, got {self.required!r}")
            if (lo < np.asarray(self.state_lo, dtype=float)).any() or (hi > np.asarray(self.state_hi, dtype=float)).any():
                raise ValueError(f"required box {[lo.tolist(), hi.tolist()]} leaves the state box X")
            out.append((tuple(float(v) for v in lo), tuple(float(v) for v in hi)))
        return tuple(out)

    def required_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """The required boxes as (K, n) arrays lo, hi (K = 0 when the system has none)."""
        lo = np.array([b[0] for b in self.required], dtype=float).reshape(-1, self.n)
        hi = np.array([b[1] for b in self.required], dtype=float).reshape(-1, self.n)
        return lo, hi

    def sample_required(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` points (about as many per box), uniform in each required box, with every box's corners first."""
        lo, hi = self.required_boxes()
        if not len(lo):
            return np.zeros((0, self.n))
        per = max(int(count) // len(lo), 1)
        parts = []
        for a, b in zip(lo, hi):
            free = np.flatnonzero(b > a)[:10]  # corners of at most 2^10 per box
            corners = np.tile(a, (2 ** len(free), 1))
            for k, i in enumerate(free):
                corners[(np.arange(len(corners)) >> k) & 1 == 1, i] = b[i]
            parts.append(np.vstack([corners, a + (b - a) * rng.random((max(per - len(corners), 0), self.n))])[:per])
        return np.vstack(parts)

    def _check_periodic(self, i: int) -> None:
        """Refuse a periodic state unless f, g and h are provably 2 pi periodic in it.

        The certificate covers X, one turn along x_i; C is invariant on the circle only if a state
        that wraps around sees the same f, g, h (and so the same h_theta: the network sees sin and
        cos of x_i).  grad h is then periodic too, being the gradient of a periodic h.
        """
        try:
            where = not_periodic_in(self.x, [("f", self.f), ("g", self.g), ("h", self.h)], i)
        except RuntimeError:
            raise ValueError(f"system '{self.name}': f, g and h must be expressions of the state symbol x only") from None
        if where is not None:
            name = self.state_names[i]
            raise ValueError(
                f"system '{self.name}': state '{name}' is marked periodic but {where} is not provably 2 pi periodic "
                f"in it ({name} may occur only inside sin, cos or tan of an integer multiple of {name} plus terms "
                f"free of {name})"
            )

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
    def relevant_states(self) -> tuple[int, ...]:
        """The states that can ever affect h along a trajectory: those h depends on, and every state that the
        dynamics (f and g) of a relevant state depend on, to the closure (structurally, on the CasADi graph).

        A state outside them (e.g. the position along a ring road whose safe set is lateral) changes neither h
        nor what the input can do about it, so the viability kernel does not depend on it.
        """
        x, n = self.x, self.n

        def depends(expr, j: int) -> bool:
            return bool(ca.depends_on(expr, x[j]))

        relevant = {j for j in range(n) if depends(self.h, j)}
        while True:
            rows = [ca.horzcat(self.f[i], self.g[i, :]) for i in sorted(relevant)]
            reached = {j for j in range(n) for row in rows if depends(row, j)}
            if reached <= relevant:
                return tuple(sorted(relevant))
            relevant |= reached

    @cached_property
    def function(self) -> ca.Function:
        """CasADi function x -> (f, g, h, grad h), all dense."""
        return ca.Function(
            casadi_name(self.name, "fgh"),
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
            return self._indicator("true_safe", self.true_safe, x)
        return self.h_values(x) >= 0

    def in_kernel(self, x: np.ndarray) -> np.ndarray | None:
        return None if self.kernel is None else self._indicator("kernel", self.kernel, x)

    def _indicator(self, what: str, fn, x) -> np.ndarray:
        """A user's indicator at points (N, n): bool (N,), or InputError with one line (it raised, or its shape is wrong)."""
        points = np.atleast_2d(x)
        try:
            out = np.asarray(fn(points), dtype=bool)
        except Exception as exc:  # noqa: BLE001 - the user's code: one line, not a traceback after the whole run
            text = " ".join(str(exc).split())[:200]
            raise InputError(f"system '{self.name}': its {what} function raised {type(exc).__name__}: {text}") from None
        if out.shape != (len(points),):
            raise InputError(f"system '{self.name}': its {what} function returned shape {out.shape} for {len(points)} "
                             f"points; it must return one bool per point, shape ({len(points)},)")
        return out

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
