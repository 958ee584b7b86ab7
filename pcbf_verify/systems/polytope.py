"""The input set U = {u : A u <= b}: its vertices, enumerated scale-invariantly and checked against every row."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

# A kept vertex satisfies every constraint within this, relative to its own size (float rounding, not slack).
_VERTEX_RTOL = 1e-12
# m constraints whose unit-scaled rows have a condition number above this do not define a vertex here.
_COND_MAX = 1e10
# Two kept vertices closer than this, relative to the largest |coordinate| of a vertex, are one vertex.
_MERGE_RTOL = 1e-10
# U may reach beyond a face of the hull of the vertices by at most this, relative to the hull's width.
_FACE_TOL = 1e-6
# A vertex within _VERTEX_RTOL of U but outside it (rounding) moves toward the vertices' mean by at most this share of
# the way until it satisfies every row exactly; one that needs more is refused.
_PULL_MAX = 1e-6
# Vertex enumeration solves one m x m system per m constraints; beyond this many it is refused.
_MAX_SUBSETS = 2_000_000


@dataclass(frozen=True)
class InputPolytope:
    """The input set U = {u : A u <= b}, with its vertices enumerated once.

    The certified condition takes the maximum over ``vertices`` as the supremum over U, which holds
    only when ``vertices`` is U's vertex set: a point outside U would certify a barrier that no
    input in U satisfies.  So every polytope is checked when it is made (also one built directly):
    each vertex satisfies every row within float rounding (relative 1e-12) and is then moved inside U
    by the few ulps that rounding put it outside (every row holds exactly, in rational arithmetic),
    and U reaches beyond no face of the hull of the vertices (one LP per face), so the hull is U
    itself up to 1e-6 of its width (no vertex lost).
    ``A`` and ``b`` are stored with each row scaled by a power of two (exactly the same set).
    """

    A: np.ndarray
    b: np.ndarray
    vertices: np.ndarray  # (k, m)
    lo: np.ndarray | None = None  # set when U is a box
    hi: np.ndarray | None = None

    def __post_init__(self):
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        b = np.asarray(self.b, dtype=float).ravel()
        vertices = np.atleast_2d(np.asarray(self.vertices, dtype=float))
        if A.ndim != 2 or A.shape[1] < 1 or A.shape[0] != b.size:
            raise ValueError(f"input polytope: A must be (k, m) with one entry of b per row, got A {A.shape}, b {b.shape}")
        if vertices.ndim != 2 or vertices.shape[1] != A.shape[1]:
            raise ValueError(f"input polytope: vertices must be (p, {A.shape[1]}), got {vertices.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b)) and np.all(np.isfinite(vertices))):
            raise ValueError("input polytope A u <= b needs finite A, b and vertices")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "vertices", vertices)
        if (self.lo is None) != (self.hi is None):
            raise ValueError("input polytope: give both lo and hi of a box, or neither")
        if self.lo is not None:
            lo, hi = _box_bounds(self.lo, self.hi)
            A_box, b_box, v_box = _box_parts(lo, hi)
            if not (np.array_equal(A, A_box) and np.array_equal(b, b_box) and np.array_equal(vertices, v_box)):
                raise ValueError("input polytope: A, b and vertices disagree with the box lo, hi")
            object.__setattr__(self, "lo", lo)
            object.__setattr__(self, "hi", hi)
        else:
            object.__setattr__(self, "vertices", _check_vertex_set(A, b, vertices))

    @classmethod
    def box(cls, lo, hi) -> "InputPolytope":
        lo, hi = _box_bounds(lo, hi)
        A, b, vertices = _box_parts(lo, hi)
        return cls(A=A, b=b, vertices=vertices, lo=lo, hi=hi)

    @classmethod
    def from_halfspaces(cls, A, b) -> "InputPolytope":
        """Enumerate the vertices of a bounded, full-dimensional polytope {A u <= b}.

        Scale-invariant: each row is first scaled by a power of two (exact) to max |a_ij| in [1, 2);
        a row a_i = 0 is dropped when b_i >= 0 (always true) and makes U empty otherwise.  Every m
        rows with condition number <= 1e10 are solved (one step of refinement with an extended-
        precision residual); a solution is kept only if it satisfies every row within 1e-12 of its
        own size, near duplicates are merged (the most feasible one stays), and the result must pass
        the check of ``__post_init__`` (no vertex lost), else U is refused as empty, lower-dimensional,
        unbounded or ill-conditioned.
        """
        A = np.atleast_2d(np.asarray(A, dtype=float))
        b = np.asarray(b, dtype=float).ravel()
        if A.ndim != 2 or A.shape[1] < 1:
            raise ValueError(f"input polytope: A must be a (k, m) matrix, got shape {A.shape}")
        k, m = A.shape
        if b.size != k:
            raise ValueError("A and b disagree in the number of constraints")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("input polytope A u <= b needs finite A and b")
        A, b = _scale_rows(A, b)
        k = len(A)
        if k < m + 1:  # a bounded set with an interior needs at least m + 1 faces
            raise ValueError("input polytope is empty, lower-dimensional or unbounded")
        if math.comb(k, m) > _MAX_SUBSETS:
            raise ValueError(
                f"input polytope has too many constraints ({k} in {m} dimensions) to enumerate its vertices; "
                "remove redundant rows"
            )
        found, worst = _vertex_candidates(A, b)
        if len(found) == 0:
            raise ValueError("input polytope is empty (no point satisfies every constraint at a vertex)")
        vertices = _merge_close(found, worst)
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
        """Whether each row of u lies in U, within ``tol`` times the width of U (plus the rounding of A u).

        The rows are compared as unit normals, so how the user scaled them does not matter, and the
        width (the largest extent of the vertices along a coordinate) does not grow with U's offset.
        """
        u = np.atleast_2d(np.asarray(u, dtype=float))
        norms = np.linalg.norm(self.A, axis=1)
        width = float(np.max(np.ptp(self.vertices, axis=0)))
        rounding = 8 * np.finfo(float).eps * (np.abs(u) @ np.abs(self.A).T + np.abs(self.b))
        return np.all(u @ self.A.T - self.b <= tol * width * norms + rounding, axis=1)


def _box_bounds(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    lo = np.atleast_1d(np.asarray(lo, dtype=float))
    hi = np.atleast_1d(np.asarray(hi, dtype=float))
    if lo.ndim != 1 or lo.shape != hi.shape or lo.size < 1:
        raise ValueError("input box needs finite lo < hi componentwise (two vectors of the same length)")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo >= hi):
        raise ValueError("input box needs finite lo < hi componentwise")
    return lo, hi


def _box_parts(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows (unit normals +-e_i) and the 2^m corners of a box; every corner satisfies every row exactly."""
    m = lo.size
    vertices = np.array(list(itertools.product(*zip(lo, hi))), dtype=float)
    A = np.vstack([np.eye(m), -np.eye(m)])
    b = np.concatenate([hi, -lo])
    return A, b, vertices


def _scale_rows(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scale each row (a_i, b_i) by a power of two (no rounding) so that max_j |a_ij| lies in [1, 2).

    A row with a_i = 0 says 0 <= b_i: dropped when true, and U is empty when false.
    """
    amax = np.max(np.abs(A), axis=1)
    zero = amax == 0
    if np.any(zero & (b < 0)):
        i = int(np.flatnonzero(zero & (b < 0))[0])
        raise ValueError(f"input polytope is empty: row {i} has a = 0 and b = {b[i]:g} < 0")
    A, b, amax = A[~zero], b[~zero], amax[~zero]
    _, exponent = np.frexp(amax)  # amax = mantissa * 2**exponent, mantissa in [0.5, 1)
    shift = 1 - exponent
    with np.errstate(over="ignore", under="ignore"):
        A = np.ldexp(A, shift[:, None])
        b = np.ldexp(b, shift)
    if not np.all(np.isfinite(b)):
        raise ValueError("input polytope: a row's b_i / |a_i| overflows; rescale the constraints")
    return A, b


def _vertex_candidates(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The solutions of every well-conditioned m of the rows that satisfy every row (relative 1e-12).

    Returns them in the order of the row combinations, with each one's largest relative violation.
    """
    k, m = A.shape
    A_ext = A.astype(np.longdouble)
    b_ext = b.astype(np.longdouble)
    norms = np.linalg.norm(A, axis=1)
    combos_all = itertools.combinations(range(k), m)
    chunk = max(1, 1_000_000 // max(k, m * m))
    kept: list[np.ndarray] = []
    worst: list[np.ndarray] = []
    while True:
        combos = np.array(list(itertools.islice(combos_all, chunk)), dtype=int).reshape(-1, m)
        if len(combos) == 0:
            break
        S = A[combos]  # (N, m, m)
        rhs = b[combos]
        sv = np.linalg.svd(S, compute_uv=False)
        good = sv[:, -1] * _COND_MAX > sv[:, 0]
        if not np.any(good):
            continue
        S, rhs, rows = S[good], rhs[good], combos[good]
        u = np.linalg.solve(S, rhs[..., None])[..., 0]
        # One step of refinement with the residual in extended precision.
        r = np.einsum("nij,nj->ni", A_ext[rows], u.astype(np.longdouble)) - b_ext[rows]
        u = u - np.linalg.solve(S, r.astype(float)[..., None])[..., 0]
        u = u[np.all(np.isfinite(u), axis=1)]
        residual = u.astype(np.longdouble) @ A_ext.T - b_ext  # (N, k), each row's violation at each solution
        size = np.max(np.abs(u), axis=1)
        allowed = (_VERTEX_RTOL * size)[:, None] * norms[None, :]
        inside = np.all(residual <= allowed, axis=1)
        if np.any(inside):
            scale = np.where(size > 0, size, 1.0)[:, None] * norms[None, :]
            kept.append(u[inside])
            worst.append(np.max((residual / scale).astype(float), axis=1)[inside])
    if not kept:
        return np.zeros((0, m)), np.zeros(0)
    return np.concatenate(kept), np.concatenate(worst)


def _merge_close(points: np.ndarray, worst: np.ndarray) -> np.ndarray:
    """Merge points within 1e-10 of the largest |coordinate| (a vertex found from several row sets).

    Of each group the point with the smallest violation stays, at the place of the group's first.
    """
    size = float(np.max(np.abs(points)))
    tol = _MERGE_RTOL * size
    reps: list[int] = []
    for j in range(len(points)):
        for slot, r in enumerate(reps):
            if np.max(np.abs(points[j] - points[r])) <= tol:
                if worst[j] < worst[r]:
                    reps[slot] = j
                break
        else:
            reps.append(j)
    return points[reps]


def _exactly_inside(A: np.ndarray, b: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Whether each point (p, m) satisfies every row A u <= b exactly (the floats as real numbers).

    Decided in extended precision with a bound of its rounding where that suffices, else in rational arithmetic.
    """
    m = A.shape[1]
    A_ext, b_ext, P_ext = (v.astype(np.longdouble) for v in (A, b, points))
    residual = P_ext @ A_ext.T - b_ext  # (p, k)
    size = np.abs(P_ext) @ np.abs(A_ext).T + np.abs(b_ext)
    err = (m + 4) * np.finfo(np.longdouble).eps * size + (m + 4) * np.finfo(np.longdouble).tiny
    inside = np.all(residual + err <= 0, axis=1)
    for j in np.flatnonzero(~inside & np.all(residual - err <= 0, axis=1)):  # too close to call in floats
        u = [Fraction(float(v)) for v in points[j]]
        inside[j] = all(sum((Fraction(float(a)) * ui for a, ui in zip(row, u)), Fraction(0)) <= Fraction(float(bi))
                        for row, bi in zip(A, b))
    return inside


def _pull_inside(A: np.ndarray, b: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """The vertices, each one outside some row (by rounding) moved toward the vertices' mean until inside U exactly.

    A vertex a few ulps outside U makes the maximum over the vertices exceed the supremum over U; a vertex
    just inside only drops a sliver of U, which claims less, never more.
    """
    inside = _exactly_inside(A, b, vertices)
    if inside.all():
        return vertices
    center = vertices.mean(axis=0)
    out = vertices.copy()
    for j in np.flatnonzero(~inside):
        t = 2.0**-60
        while t <= _PULL_MAX:
            candidate = vertices[j] + t * (center - vertices[j])
            if _exactly_inside(A, b, candidate[None])[0]:
                out[j] = candidate
                break
            t *= 2.0
        else:
            raise ValueError(f"input polytope: the vertex {vertices[j].tolist()} lies outside A u <= b and cannot be "
                             "moved inside it within rounding (ill-conditioned)")
    return out


def _check_vertex_set(A: np.ndarray, b: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Return ``vertices``, moved inside U where rounding left them outside; refuse unless they are the vertex set of
    {A u <= b} (up to float rounding).

    Soundness: every vertex satisfies every row within 1e-12 of its own size (with the rows as unit
    normals), and then, moved toward the vertices' mean by at most 1e-6 of the way, exactly, so the
    maximum over the vertices never exceeds the supremum over U.  Completeness: for every face
    n . u <= d of the hull of the vertices, one LP finds max n . u over U; U lies in the hull (no
    vertex lost, U bounded) when none of them exceeds its d by more than 1e-6 of the width of the hull.  The LPs run on a copy of U centered on the
    vertices' mean and scaled to unit width, so neither U's offset nor its size plays a part.
    """
    from scipy.optimize import linprog

    m = A.shape[1]
    norms = np.linalg.norm(A, axis=1)
    zero = norms == 0
    if np.any(zero & (b < 0)):
        raise ValueError("input polytope is empty: a row has a = 0 and b < 0")
    A, b, norms = A[~zero], b[~zero], norms[~zero]
    if len(vertices) < m + 1 or len(A) < m + 1:
        raise ValueError("input polytope is empty, lower-dimensional or unbounded")
    size = np.max(np.abs(vertices), axis=1)
    residual = vertices.astype(np.longdouble) @ A.astype(np.longdouble).T - b.astype(np.longdouble)
    outside = ~np.all(residual <= (_VERTEX_RTOL * size)[:, None] * norms[None, :], axis=1)
    if np.any(outside):
        v = vertices[int(np.flatnonzero(outside)[0])]
        raise ValueError(f"input polytope: the vertex {v.tolist()} lies outside A u <= b")
    vertices = _pull_inside(A, b, vertices)
    center = vertices.mean(axis=0)
    width = float(np.max(np.ptp(vertices, axis=0)))
    if not width > 0:
        raise ValueError("input polytope is empty, lower-dimensional or unbounded")
    z = (vertices - center) / width
    if m == 1:
        normals = np.array([[1.0], [-1.0]])
        offsets = np.array([z.max(), -z.min()])
    else:
        from scipy.spatial import ConvexHull, QhullError

        try:
            hull = ConvexHull(z)
        except (QhullError, ValueError):
            raise ValueError("input polytope is lower-dimensional (its vertices span no full-dimensional set)") from None
        # A triangulated face appears once per simplex: keep one of each.
        _, first = np.unique(np.round(hull.equations, 12), axis=0, return_index=True)
        normals = hull.equations[np.sort(first), :m]
        offsets = -hull.equations[np.sort(first), m]
    unit_A = A / norms[:, None]
    unit_b = (b / norms - unit_A @ center) / width
    for normal, offset in zip(normals, offsets):
        res = linprog(-normal, A_ub=unit_A, b_ub=unit_b, bounds=[(None, None)] * m, method="highs")
        if res.status == 3:
            raise ValueError(
                "input polytope is unbounded, or so ill-conditioned (tiny coefficients, nearly parallel constraints) "
                "that an LP over it finds no bound"
            )
        if res.status != 0 or -res.fun > offset + _FACE_TOL:
            raise ValueError(
                "input polytope is ill-conditioned or misses a vertex: U reaches beyond a face of the hull of its "
                "vertices (a vertex found only from nearly parallel constraints, or a very sharp or tiny face)"
            )
    return vertices
