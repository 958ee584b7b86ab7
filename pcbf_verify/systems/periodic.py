"""Periodic states: the proof that f, g and h are 2 pi periodic in a state marked periodic (exact, on the CasADi
graph), and the one map of points into a periodic state's range."""

from __future__ import annotations

import math
from fractions import Fraction

import casadi as ca
import numpy as np


def wrap_periodic(x: np.ndarray, periodic, lo, hi) -> np.ndarray:
    """A float copy of points x (N, n) with each periodic coordinate i mapped into [lo_i, hi_i) modulo hi_i - lo_i."""
    x = np.array(x, dtype=float, copy=True)
    for i, p in enumerate(periodic):
        if p:
            x[:, i] = lo[i] + np.mod(x[:, i] - lo[i], hi[i] - lo[i])
    return x

_PERIODIC_OPS = (ca.OP_SIN, ca.OP_COS, ca.OP_TAN)  # period 2 pi (tan: pi), so k x_i + r is safe for integer k


def not_periodic_in(x: ca.SX, outputs: list[tuple[str, ca.SX]], i: int) -> str | None:
    """Return the first output entry not provably 2 pi periodic in x[i] (e.g. ``"f[1]"``), or None.

    A sound structural proof, exact in rational arithmetic.  The algorithm of the expressions is
    walked once; each node is classified as ``k`` (a Fraction: the node is k x_i + r with r free
    of x_i, where r may use the periodic sub-terms found so far as if they were free symbols) or
    None (no such form is known).  sin, cos and tan of a node of class k with k an integer are
    2 pi periodic in x_i (their argument moves by 2 pi k) and become class 0.  Sums, differences,
    negation and multiplication or division by a numeric constant combine k exactly; any other
    operation keeps class 0 only when all its operands have class 0.  An output of class 0 is a
    function of x_{-i} and of 2 pi periodic terms, so it is 2 pi periodic in x_i.
    """
    fn = ca.Function("periodic_check", [x], [expr for _, expr in outputs])

    def label(k: int, nz: int) -> str:
        name, shape = outputs[k][0], outputs[k][1].shape
        rows, cols = fn.sparsity_out(k).get_triplet()
        if shape == (1, 1):
            return name
        return f"{name}[{rows[nz]}]" if shape[1] == 1 else f"{name}[{rows[nz]}, {cols[nz]}]"

    zero = Fraction(0)
    coef: dict[int, Fraction | None] = {}
    const: dict[int, float] = {}
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        ins = list(fn.instruction_input(k))
        outs = list(fn.instruction_output(k))
        if op == ca.OP_OUTPUT:
            if coef.get(ins[0]) != zero:
                return label(outs[0], outs[1])
            continue
        value: float | None = None
        if op == ca.OP_CONST:
            result: Fraction | None = zero
            value = float(fn.instruction_constant(k))
        elif op == ca.OP_INPUT:
            result = Fraction(1) if ins[1] == i else zero
        else:
            args = [coef.get(j) for j in ins]
            values = [const.get(j) for j in ins]
            result = None
            if all(a == zero for a in args):
                result = zero
            elif any(a is None for a in args):
                result = None
            elif op in _PERIODIC_OPS:
                result = zero if args[0].denominator == 1 else None
            elif op == ca.OP_NEG:
                result = -args[0]
            elif op == ca.OP_TWICE:
                result = 2 * args[0]
            elif op == ca.OP_ASSIGN:
                result = args[0]
            elif op == ca.OP_ADD:
                result = args[0] + args[1]
            elif op == ca.OP_SUB:
                result = args[0] - args[1]
            elif op == ca.OP_MUL:
                for a, other in ((args[0], values[1]), (args[1], values[0])):
                    if a != zero and other is not None and math.isfinite(other):
                        result = a * Fraction(other)
            elif op == ca.OP_DIV:
                if args[1] == zero and values[1] is not None and math.isfinite(values[1]) and values[1] != 0:
                    result = args[0] / Fraction(values[1])
        for o in outs:
            coef[o] = result
            if value is None:
                const.pop(o, None)
            else:
                const[o] = value
    return None
