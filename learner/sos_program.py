"""The SDP side of the SOS synthesis: polynomials affine in unknowns, Gram matrices, one solve (learner/sos.py).

Constraints are kept as coefficient equalities, one per monomial, assembled into one sparse matrix
before cvxpy sees them (cvxpy's per-scalar overhead would dominate otherwise).  The solver is named
explicitly (Clarabel; SCS as the large-scale fallback).
"""

from __future__ import annotations

import itertools

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from pcbf_verify.polynomial import Poly, p_degree

# Affine polynomials in the unknowns ----------------------------------------------------------

class LinPoly:
    """A polynomial whose coefficients are affine in unknowns: {monomial: {key: coefficient}}, key None = constant."""

    def __init__(self, terms: dict | None = None):
        self.terms = terms or {}

    @classmethod
    def known(cls, p: Poly) -> LinPoly:
        return cls({e: {None: c} for e, c in p.items()})

    def is_known(self) -> bool:
        return all(set(m) <= {None} for m in self.terms.values())

    def __add__(self, other: LinPoly) -> LinPoly:
        out = {e: dict(m) for e, m in self.terms.items()}
        for e, m in other.terms.items():
            dst = out.setdefault(e, {})
            for k, c in m.items():
                dst[k] = dst.get(k, 0.0) + c
        return LinPoly(out)

    def scale(self, s: float) -> LinPoly:
        return LinPoly({e: {k: c * s for k, c in m.items()} for e, m in self.terms.items()})

    def __sub__(self, other: LinPoly) -> LinPoly:
        return self + other.scale(-1.0)

    def __mul__(self, other: LinPoly) -> LinPoly:
        if not self.is_known() and not other.is_known():
            raise ValueError("a product of two unknown polynomials is bilinear: fix one of them")
        known, lin = (self, other) if self.is_known() else (other, self)
        out: dict = {}
        for ea, ma in known.terms.items():
            ca_ = ma.get(None, 0.0)
            if ca_ == 0:
                continue
            for eb, mb in lin.terms.items():
                dst = out.setdefault(tuple(i + j for i, j in zip(ea, eb)), {})
                for k, c in mb.items():
                    dst[k] = dst.get(k, 0.0) + ca_ * c
        return LinPoly(out)

    def deriv(self, j: int) -> LinPoly:
        out: dict = {}
        for e, m in self.terms.items():
            if e[j]:
                d = list(e)
                d[j] -= 1
                dst = out.setdefault(tuple(d), {})
                for k, c in m.items():
                    dst[k] = dst.get(k, 0.0) + c * e[j]
        return LinPoly(out)

    def value(self, values: dict) -> Poly:
        """The polynomial with the unknowns replaced by their values {block: flat array}."""
        out: Poly = {}
        for e, m in self.terms.items():
            v = sum(c * (1.0 if k is None else values[k[0]][k[1]]) for k, c in m.items())
            if v != 0:
                out[e] = float(v)
        return out


def monomials(nvar: int, degree: int, reduced: tuple = ()) -> list[tuple[int, ...]]:
    """Every exponent tuple of total degree <= degree, graded; at most 1 in the ``reduced`` variables.

    A cosine feature is reduced: modulo s^2 + c^2 - 1 every polynomial equals one of degree <= 1 in c,
    so Gram bases and b need no higher power of c (a square of such a basis still spans every SOS modulo
    the ideal), which keeps the SDP small.
    """
    out = []
    for d in range(degree + 1):
        for combo in itertools.combinations_with_replacement(range(nvar), d):
            e = [0] * nvar
            for j in combo:
                e[j] += 1
            if all(e[j] <= 1 for j in reduced):
                out.append(tuple(e))
    return out


class Program:
    """The blocks of one SDP: Gram matrices (PSD), free coefficient vectors, scalars; equalities per monomial."""

    def __init__(self, nvar: int, reduced: tuple = ()):
        self.nvar = nvar
        self.reduced = reduced
        self.blocks: list = []
        self.psd: list[int] = []
        self.equalities: list[LinPoly] = []
        self.constraints: list = []

    def _block(self, var) -> int:
        self.blocks.append(var)
        return len(self.blocks) - 1

    def free(self, degree: int, reduced: bool = False) -> LinPoly:
        basis = monomials(self.nvar, degree, self.reduced if reduced else ())
        b = self._block(cp.Variable(len(basis)))
        return LinPoly({e: {(b, i): 1.0} for i, e in enumerate(basis)})

    def scalar(self, nonneg: bool = False) -> tuple[int, LinPoly]:
        b = self._block(cp.Variable(1, nonneg=nonneg))
        return b, LinPoly({(0,) * self.nvar: {(b, 0): 1.0}})

    def sos(self, degree: int) -> tuple[int, LinPoly]:
        """m(z)^T Q m(z), Q PSD, with m every monomial of degree <= degree / 2."""
        basis = monomials(self.nvar, degree // 2, self.reduced)
        k = len(basis)
        b = self._block(cp.Variable((k, k), PSD=True))
        self.psd.append(b)
        terms: dict = {}
        for a in range(k):
            for c in range(k):
                e = tuple(i + j for i, j in zip(basis[a], basis[c]))
                terms.setdefault(e, {})[(b, a + k * c)] = 1.0  # column-major vec index
        return b, LinPoly(terms)

    def in_quadratic_module(self, p: LinPoly, degree: int, region: list[Poly], ideal: list[Poly]) -> None:
        """p in Sigma + sum_j tau_j g_j + <ideal>, every part of degree <= degree (even)."""
        rhs = self.sos(degree)[1]
        for g in region:
            rhs = rhs + self.sos(degree - even_up(p_degree(g)))[1] * LinPoly.known(g)
        for e in ideal:
            rhs = rhs + self.free(degree - p_degree(e)) * LinPoly.known(e)
        self.equalities.append(p - rhs)

    def flat(self, b: int):
        var = self.blocks[b]
        return cp.vec(var, order="F") if len(var.shape) == 2 else var

    def solve(self, objective, solver: str) -> tuple[dict, dict]:
        """Solve; return the block values and the size and time figures. Raises RuntimeError if no solver succeeds."""
        keys = {}
        for eq in self.equalities:
            for e in eq.terms:
                keys.setdefault(e, len(keys))
        offsets = np.cumsum([0] + [int(np.prod(v.shape)) for v in self.blocks])
        rows, cols, vals = [], [], []
        const = np.zeros(len(keys) * len(self.equalities))
        r0 = 0
        for eq in self.equalities:
            for e, m in eq.terms.items():
                for k, c in m.items():
                    if k is None:
                        const[r0 + keys[e]] += c
                    else:
                        rows.append(r0 + keys[e])
                        cols.append(offsets[k[0]] + k[1])
                        vals.append(c)
            r0 += len(keys)
        A = sp.csr_matrix((vals, (rows, cols)), shape=(r0, offsets[-1]))
        used = np.unique(A.nonzero()[0]) if A.nnz else np.zeros(0, dtype=int)
        live = np.union1d(used, np.flatnonzero(const))
        x = cp.hstack([self.flat(b) for b in range(len(self.blocks))])
        problem = cp.Problem(objective, [A[live] @ x + const[live] == 0, *self.constraints])
        figures = {"psd_blocks": len(self.psd), "largest_block": max(self.blocks[b].shape[0] for b in self.psd),
                   "scalar_unknowns": int(offsets[-1]), "equalities": int(len(live))}
        for name in [solver] + (["SCS"] if solver != "SCS" else []):
            try:
                problem.solve(solver=getattr(cp, name))
            except cp.error.SolverError:
                continue
            if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                figures.update(solver=name, status=problem.status, solve_seconds=float(problem.solver_stats.solve_time or 0.0))
                return {b: np.asarray(self.flat(b).value, dtype=float) for b in range(len(self.blocks))}, figures
        raise RuntimeError(f"the SDP was not solved (status {problem.status})")


def even_up(d: int) -> int:
    return d + (d % 2)
