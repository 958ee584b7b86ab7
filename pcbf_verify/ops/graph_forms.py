"""Linear forms of a system's CasADi graph: every node as two affine functions of dx = x - mid over a box.

The mean-value form of grad h bounds it with the interval Hessian over the box, and interval
arithmetic loses the correlation between the parts of an expression: the soft-min of the catalog's
constraints, exp(-k h_i) / sum_j exp(-k h_j), gets an interval Hessian of width 0.9 on boxes where grad h
varies by 1e-5 (the double integrator, boxes of 0.8 % x 0.2 % of X).  Walking the graph with linear
forms keeps the numerator and the denominator as lines in the same dx, so the quotient stays tight.

Each node is a pair (Form, Interval): the form, and its range intersected with the node's natural
interval enclosure (the same op in interval arithmetic), on which the next op's relaxation is built.
Smooth unary ops use the parallel-chord relaxation of ``pcbf_verify.ops.activations`` (rigorous for
its float slope); products use ``product`` (McCormick), quotients the product with the relaxed
reciprocal; |.|, min, max and a general power keep only their interval enclosure.  A node whose
natural enclosure is unbounded (a domain error may occur there) makes every output of that box
unbounded, as in ``pcbf_verify.interval.program_bounds``.
"""

from __future__ import annotations

import numpy as np

from pcbf_verify import interval as iv
from pcbf_verify.graph import Program
from pcbf_verify.interval import Interval, intersect
from pcbf_verify.ops.linear import Form, add, bounds, box_frame, constant, product, relax, scale, square

_ENCLOSE = {
    "sqrt": lambda Y: (iv.sqrt(Y), iv.scale(iv.inv(iv.sqrt(Y)), 0.5)),
    "sin": lambda Y: (iv.sin(Y), iv.cos(Y)),
    "cos": lambda Y: (iv.cos(Y), iv.neg(iv.sin(Y))),
    "tan": lambda Y: (iv.tan(Y), iv.add(Interval(np.float64(1.0)), iv.sq(iv.tan(Y)))),
    "exp": lambda Y: (iv.exp(Y), iv.exp(Y)),
    "log": lambda Y: (iv.log(Y), iv.inv(Y)),
    "tanh": lambda Y: (iv.tanh(Y), iv.sub(Interval(np.float64(1.0)), iv.sq(iv.tanh(Y)))),
    "inv": lambda Y: (iv.inv(Y), iv.neg(iv.sq(iv.inv(Y)))),
    "log1p": lambda Y: (iv.log1p(Y), iv.inv(iv.add(Interval(np.float64(1.0)), Y))),
    "expm1": lambda Y: (iv.expm1(Y), iv.exp(Y)),
}


def _negated(f: Form) -> Form:
    """-f: its sides swap (exact in floats)."""
    return Form(-f.gu, -f.ru, -f.gl, -f.rl)


class FormBackend:
    """``Program.run`` over (Form, Interval) pairs for K boxes with radii ``rad`` (K, n)."""

    def __init__(self, rad: np.ndarray):
        self.rad = rad
        self.K, self.n = rad.shape
        self.invalid = np.zeros(self.K, dtype=bool)
        self.interval = iv.IntervalBackend()

    def _pair(self, form: Form, natural: Interval) -> tuple[Form, Interval]:
        natural = Interval(np.broadcast_to(natural.lo, (self.K,)), np.broadcast_to(natural.hi, (self.K,)))
        bad = np.isneginf(natural.lo) | np.isposinf(natural.hi) | np.isnan(natural.lo) | np.isnan(natural.hi)
        self.invalid |= bad
        return form, intersect(bounds(form, self.rad), natural)

    def const(self, value: float, batch: int):
        v = np.full(self.K, float(value))
        return Form(np.zeros((self.K, self.n)), v, np.zeros((self.K, self.n)), v.copy()), Interval(v, v.copy())

    def unary(self, name: str, a):
        f, A = a
        natural = self.interval.unary(name, A)
        if name == "assign":
            return a
        if name == "neg":
            return _negated(f), natural
        if name == "twice":
            return self._pair(scale(f, np.float64(2.0), self.rad), natural)
        if name == "sq":
            return self._pair(square(f, A, self.rad), natural)
        if name in _ENCLOSE:
            return self._pair(relax(f, A, _ENCLOSE[name], self.rad), natural)
        return self._pair(constant(natural, self.K, self.n), natural)  # fabs: its enclosure only

    def binary(self, name: str, a, b, b_const):
        (f, A), (g, B) = a, b
        natural = self.interval.binary(name, A, B, b_const)
        rad = self.rad
        if name == "add":
            return self._pair(add(f, g, rad), natural)
        if name == "sub":
            return self._pair(add(f, _negated(g), rad), natural)
        if name == "mul":
            return self._pair(product(f, g, A, B, rad), natural)
        if name == "div":
            inv_b = relax(g, B, _ENCLOSE["inv"], rad)
            inv_range = intersect(bounds(inv_b, rad), iv.inv(B))
            return self._pair(product(f, inv_b, A, inv_range, rad), natural)
        if name == "constpow" and b_const is not None:
            p = float(b_const)

            def power(Y, p=p):
                return iv.constpow(Y, p), iv.scale(iv.constpow(Y, p - 1.0), p)

            return self._pair(relax(f, A, power, rad), natural)
        return self._pair(constant(natural, self.K, self.n), natural)  # fmin, fmax, pow: the enclosure only


def graph_forms(program: Program, lo: np.ndarray, hi: np.ndarray) -> list[list[tuple[Form, Interval]]]:
    """Linear forms (and ranges) of every output element of a one-input program over boxes (K, n), column-major.

    Boxes where a node's natural enclosure is unbounded get unbounded forms for every output.
    """
    lo = np.atleast_2d(np.asarray(lo, dtype=float))
    hi = np.atleast_2d(np.asarray(hi, dtype=float))
    K, n = lo.shape
    mid, rad = box_frame(lo, hi)
    backend = FormBackend(rad)
    eye = np.eye(n)
    inputs = [[(Form(np.repeat(eye[None, :, j], K, 0), mid[:, j].copy(), np.repeat(eye[None, :, j], K, 0),
                     mid[:, j].copy()), Interval(lo[:, j], hi[:, j])) for j in range(n)]]
    outs = program.run(backend, inputs, K)
    bad = backend.invalid
    result = []
    for values in outs:
        row = []
        for f, A in values:
            if bad.any():
                f = Form(np.where(bad[:, None], 0.0, f.gl), np.where(bad, -np.inf, f.rl),
                         np.where(bad[:, None], 0.0, f.gu), np.where(bad, np.inf, f.ru))
                A = Interval(np.where(bad, -np.inf, A.lo), np.where(bad, np.inf, A.hi))
            row.append((f, A))
        result.append(row)
    return result


def graph_ranges(program: Program, lo: np.ndarray, hi: np.ndarray) -> list[Interval]:
    """The ranges of every output over boxes (K, n) from the graph forms, each (K, rows, cols) as ``program_bounds``."""
    K = np.atleast_2d(lo).shape[0]
    result = []
    for (rows, cols), values in zip(program.out_shapes, graph_forms(program, lo, hi)):
        if not values:
            result.append(Interval(np.zeros((K, rows, cols))))
            continue
        ls = np.stack([np.broadcast_to(A.lo, (K,)) for _, A in values], axis=1)
        hs = np.stack([np.broadcast_to(A.hi, (K,)) for _, A in values], axis=1)
        result.append(Interval(ls.reshape(K, cols, rows).transpose(0, 2, 1), hs.reshape(K, cols, rows).transpose(0, 2, 1)))
    return result


def stack(pairs: list[tuple[Form, Interval]], shape: tuple) -> tuple[Form, Interval]:
    """One Form (K, *shape) and its range from a row-major list of scalar (Form, Interval) pairs."""
    K, n = pairs[0][0].gl.shape
    gl = np.stack([f.gl for f, _ in pairs], axis=-1).reshape(K, n, *shape)
    gu = np.stack([f.gu for f, _ in pairs], axis=-1).reshape(K, n, *shape)
    rl = np.stack([f.rl for f, _ in pairs], axis=-1).reshape(K, *shape)
    ru = np.stack([f.ru for f, _ in pairs], axis=-1).reshape(K, *shape)
    lo = np.stack([A.lo for _, A in pairs], axis=-1).reshape(K, *shape)
    hi = np.stack([A.hi for _, A in pairs], axis=-1).reshape(K, *shape)
    return Form(gl, rl, gu, ru), Interval(lo, hi)


def system_forms(program: Program, lo: np.ndarray, hi: np.ndarray, k: int) -> dict:
    """Graph forms of the system program's outputs h, grad h and F = [f + g v] (n x k): h (K,), grad_h (K, n),
    F (K, k, n), each a (Form, Interval) pair; for the second-order program also the ranges of the Hessian of h
    (hess_h, K x n x n) and of dF_v/dx (JF, K x k x n x n), which tighten the mean-value forms."""
    outs = graph_forms(program, lo, hi)
    n = np.atleast_2d(lo).shape[1]
    F_rows = [outs[2][v * n + i] for v in range(k) for i in range(n)]  # column-major n x k -> (v, i) row-major
    res = {"h": stack(outs[0], ()), "grad_h": stack(outs[1], (n,)), "F": stack(F_rows, (k, n))}
    if len(outs) >= 5:
        H = [outs[3][j * n + i] for i in range(n) for j in range(n)]  # n x n, column-major
        res["hess_h"] = stack(H, (n, n))[1]
        J = [outs[4][j * (k * n) + r] for r in range(k * n) for j in range(n)]  # (k n) x n, column-major
        res["JF"] = stack(J, (k, n, n))[1]
    return res
