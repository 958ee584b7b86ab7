"""The second-order form: quadratic models of c_v and h_theta on a box, decided on sub-boxes.

On a box B with centre x0, for y = x - x0 (Taylor with the integral remainder)

    c_v(x0 + y) = c_v(x0) + grad c_v(x0) . y + y^T M y / 2,   M in the interval Hessian of c_v over B,

and the same for h_theta.  The centre values and gradients are enclosures at the point (tight); the
Hessians are enclosures over B (``Barrier.raw_bounds`` order 3: the network's third derivatives
in matrix form and the system's from its CasADi graph).  The model's error is the spread of the
Hessian over B times |y|^2, third order where the linear bounds' is second order: near a stretch
of the boundary of C where c is nearly 0, the linear bounds must split until their gap is below c,
the quadratic model much sooner (benchmarks/prover_anatomy.py measured what it can save).

The claim "c >= margin wherever h_theta >= level" is decided on a grid of m^n sub-boxes of B: a
sub-box is outside when the model's upper bound of h_theta is below level on it, proved when for
some vertex v the model's lower bound of c_v on {h_theta >= level} (the Lagrangian bound of
``ops.linear``, with the quadratic part a constant on the sub-box) clears the margin.  B is
proved when every sub-box is outside or proved (and not all are outside), outside when all are.
Every step is interval arithmetic rounded outward, so the decision is as sound as the interval forms.
"""

from __future__ import annotations

import itertools

import numpy as np

from certify.search import Children
from pcbf_verify.bounds import mean_value
from pcbf_verify.interval import Interval, add, down, intersect, isum, scale, sub, sum_up, up

SUBDIVISIONS = {1: 32, 2: 32, 3: 4, 4: 2, 5: 2, 6: 2}  # sub-boxes per axis by state count; above 6 states the form is not used
MAX_FOURTH_ORDER_DIM = 3  # up to here the Hessians over a box are also bounded by their mean-value forms
_LAMBDA_SCALES = (0.5, 1.0, 2.0)
SPLIT_ASPECT = 0.1  # the split rule below only picks sides at least this fraction of the widest (scaled) side


def subdivisions(n: int) -> int:
    """Sub-boxes per axis for n states (0: the form is not used)."""
    return SUBDIVISIONS.get(n, 0)


def available(barrier) -> bool:
    """Whether the barrier gives third-order enclosures (a network barrier on a smooth system) and n allows it."""
    return (hasattr(barrier, "has_third_order") and subdivisions(barrier.system.n) > 0
            and barrier.has_third_order())


def _edges(lo: np.ndarray, hi: np.ndarray, m: int) -> np.ndarray:
    """Sub-box edges in x (K, n, m + 1): a tiling of each box, its outer edges exactly lo and hi.

    The sub-boxes' offsets from the centre are enclosed from these floats (rounded outward), so a
    decided sub-box is decided on the very floats that the search records for it.
    """
    t = np.linspace(0.0, 1.0, m + 1)
    E = lo[:, :, None] + (hi - lo)[:, :, None] * t
    E[:, :, 0], E[:, :, -1] = lo, hi
    # Monotone even after rounding, and inside [lo, hi]: no sub-box reaches out of the box its models hold on.
    return np.minimum(np.maximum.accumulate(E, axis=2), hi[:, :, None])


def _point_mul(M: Interval, y: np.ndarray) -> Interval:
    """M * y for an interval M and a point y (two products instead of four), rounded outward."""
    with np.errstate(invalid="ignore", over="ignore"):
        p, q = M.lo * y, M.hi * y
        return Interval(down(np.minimum(p, q)), up(np.maximum(p, q)))


def _mag_dot_up(glo: np.ndarray, ghi: np.ndarray, w: np.ndarray) -> np.ndarray:
    """An upper bound of sum_i max(|glo_i|, |ghi_i|) w_i over the last axis (w >= 0): of |g . u| for |u_i| <= w_i.

    Every term is rounded up and the float sum of the n non-negative terms gets the same error bound as
    ``isum``'s; a NaN (an undefined enclosure) stays NaN, and a NaN never decides a box.
    """
    with np.errstate(invalid="ignore", over="ignore"):
        return sum_up(up(np.maximum(np.abs(glo), np.abs(ghi)) * w), -1)


def _quadratic(yc: np.ndarray, w: np.ndarray, M: Interval) -> tuple[Interval, Interval]:
    """y^T M y / 2 on sub-boxes y = yc + u, |u_i| <= w_i, centred: (constant part, slope M yc of the part linear in u).

    y^T M y / 2 = yc^T M yc / 2 + (M yc) . u + u^T M u / 2 for a symmetric M; each part is enclosed for every
    M in the interval matrix: u_i u_j lies in [-w_i w_j, w_i w_j] (i != j) and u_i^2 in [0, w_i^2].
    yc, w: (K, S, n); M: (K, n, n), or (K, k, n, n) per vertex (then k after S).
    """
    if M.lo.ndim == 4:
        yc, w, M = yc[:, :, None, :], w[:, :, None, :], M[:, None]  # (K, S, 1, n) and (K, 1, k, n, n)
    else:
        M = M[:, None]  # (K, 1, n, n)
    slope = isum(_point_mul(M, yc[..., None, :]), -1)  # (.., n): sum_j M_ij yc_j
    centre = isum(_point_mul(slope, yc), -1)
    n = yc.shape[-1]
    eye = np.eye(n, dtype=bool)
    with np.errstate(invalid="ignore", over="ignore"):
        ww = up(w[..., :, None] * w[..., None, :])  # (.., n, n), >= w_i w_j
        off = np.where(eye, 0.0, np.maximum(np.abs(M.lo), np.abs(M.hi)))
        cross = sum_up(sum_up(up(off * ww), -1), -1)
        d_lo = np.diagonal(np.minimum(M.lo, 0.0), axis1=-2, axis2=-1)
        d_hi = np.diagonal(np.maximum(M.hi, 0.0), axis1=-2, axis2=-1)
        w2 = np.diagonal(ww, axis1=-2, axis2=-1)
        diag = isum(Interval(down(d_lo * w2), up(d_hi * w2)), -1)
        spread = Interval(down(diag.lo - cross), up(diag.hi + cross))
    return scale(add(centre, spread), 0.5), slope


SUB_ELEMENTS = 4_000_000  # boxes per chunk x sub-boxes x vertices x n^2: ~32 MB per array of the sub-box models
CHUNK_ELEMENTS = 2_000_000  # boxes per chunk x n^3 x widest layer: the third derivatives' arrays stay ~100 MB


def decide_second_order(barrier, lo: np.ndarray, hi: np.ndarray, margin: float, level: float, fourth: bool = False):
    """Return (proved, outside, bound, axis, children) for boxes (K, n) by the quadratic models (module docstring).

    ``bound`` is the smallest proved lower bound of c over the box's proved sub-boxes (NaN where not proved);
    ``axis`` the side to split an undecided box along: the one whose Hessian spread adds most to the models'
    error, sum_j width(M)_ij r_i r_j over c_v and h_theta (on the committed pendulum 3 336 boxes against 4 334
    with the linear bounds' gap rule; -1 where decided); ``children`` the undecided boxes' halves along that
    side, shrunk to their undecided sub-boxes, and their decided pieces (``_children``).
    ``fourth`` also bounds the Hessians over each box by their mean-value forms (fourth derivatives; up to
    MAX_FOURTH_ORDER_DIM states): on the committed models 5-11 % fewer boxes for about 2.5-3 times the time.
    Boxes go in chunks, so the derivative tensors (K x n^3 or n^4 per neuron) stay bounded in memory.
    """
    K, n = lo.shape
    fourth = fourth and fourth_available(barrier)
    width = max((W.shape[0] for W, _ in barrier.network_form().weights), default=1)
    chunk = max(1, CHUNK_ELEMENTS // (n ** (4 if fourth else 3) * width))
    # The sub-box arrays (K x S x vertices x n^2 for the Hessian parts) stay bounded too.
    chunk = max(1, min(chunk, SUB_ELEMENTS // (subdivisions(n) ** n * len(barrier.system.inputs.vertices) * n * n)))
    starts = range(0, K, chunk)
    parts = [_decide(barrier, lo[i:i + chunk], hi[i:i + chunk], margin, level, fourth) for i in starts]
    if not parts:
        empty = np.zeros((0, 2, n))
        return (np.zeros(0, bool), np.zeros(0, bool), np.zeros(0), np.zeros(0, int),
                Children(np.zeros(0, int), empty, empty, np.zeros((0, 2), bool), empty, np.zeros(0), empty))
    kids = [p[4] for p in parts]
    children = Children(index=np.concatenate([c.index + i for c, i in zip(kids, starts)]),
                        **{k: np.concatenate([getattr(c, k) for c in kids])
                           for k in ("lo", "hi", "keep", "proved", "proved_bound", "outside")})
    return (*(np.concatenate([p[j] for p in parts]) for j in range(4)), children)


def fourth_available(barrier) -> bool:
    """Whether the Hessians' mean-value forms can be used: fourth-order enclosures and n small enough."""
    return barrier.system.n <= MAX_FOURTH_ORDER_DIM and barrier.has_fourth_order()


def hessian_enclosures(barrier, lo: np.ndarray, hi: np.ndarray, mid: np.ndarray, fourth: bool):
    """Enclosures at the centres (order 2, and 3 when used) and the Hessians of h_theta and c_v over the boxes:
    natural (order 3), and with ``fourth`` also intersected with their mean-value forms (order 4)."""
    if not fourth:
        return barrier.raw_bounds(mid, mid, order=2), barrier.raw_bounds(lo, hi, order=3)
    at, box = barrier.raw_bounds(mid, mid, order=3), barrier.raw_bounds(lo, hi, order=4)
    dx = Interval(down(lo - mid), up(hi - mid))
    box["hess_h_theta"] = intersect(box["hess_h_theta"], mean_value(at["hess_h_theta"], box["third_h_theta"], dx))
    box["hess_c_v"] = intersect(box["hess_c_v"], mean_value(at["hess_c_v"], box["third_c_v"], dx))
    return at, box


def _decide(barrier, lo: np.ndarray, hi: np.ndarray, margin: float, level: float, fourth: bool):
    K, n = lo.shape
    m = subdivisions(n)
    mid = np.minimum(np.maximum(0.5 * (lo + hi), lo), hi)
    at, box = hessian_enclosures(barrier, lo, hi, mid, fourth)
    E = _edges(lo, hi, m)
    cells = np.array(list(itertools.product(range(m), repeat=n)))  # (S, n)
    axes = np.arange(n)
    a, b = down(E[:, axes, cells] - mid[:, None]), up(E[:, axes, cells + 1] - mid[:, None])  # (K, S, n), y = x - mid
    yc = np.minimum(np.maximum(0.5 * (a + b), a), b)
    w = up(np.maximum(yc - a, b - yc))  # |u| <= w for u = y - yc on each sub-box
    # Each model is  value + slope . u  on a sub-box: value = f0 + g . yc + (quadratic), slope = g + M yc.
    qh, sh = _quadratic(yc, w, box["hess_h_theta"])
    g_h = at["grad"][:, None, :]  # (K, 1, n)
    h_rest = add(add(at["h_theta"][:, None], isum(_point_mul(g_h, yc), -1)), qh)  # (K, S)
    gh = add(g_h, sh)  # (K, S, n)
    h_hi = up(h_rest.hi + _mag_dot_up(gh.lo, gh.hi, w))
    outside = h_hi < level  # (K, S)
    # c_v on each sub-box: lower bounds on {h_theta >= level} by the Lagrangian
    qc, sc = _quadratic(yc, w, box["hess_c_v"])  # (K, S, k), (K, S, k, n)
    g_c = at["grad_c_v"][:, None, :, :]  # (K, 1, k, n)
    c_rest = add(add(at["c_v"][:, None, :], isum(_point_mul(g_c, yc[:, :, None, :]), -1)), qc)  # (K, S, k)
    gc = add(g_c, sc)  # (K, S, k, n)
    wv = w[:, :, None, :]
    best = down(c_rest.lo - _mag_dot_up(gc.lo, gc.hi, wv))  # lam = 0
    mid_gc = 0.5 * (gc.lo + gc.hi)
    mid_gh = 0.5 * (gh.lo + gh.hi)[:, :, None, :]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratios = [mid_gc[..., i] / mid_gh[..., i] for i in range(n)]
        proj = np.sum(mid_gc * mid_gh, axis=-1) / np.sum(mid_gh * mid_gh, axis=-1)
    candidates = [*ratios, *(proj * f for f in _LAMBDA_SCALES)]
    h_shift = sub(h_rest, Interval(np.float64(level)))[:, :, None]  # (K, S, 1)
    gh_lo, gh_hi = gh.lo[:, :, None, :], gh.hi[:, :, None, :]
    for lam in candidates:
        L = np.where(np.isfinite(lam) & (lam > 0), lam, 0.0)  # (K, S, k), a point >= 0
        with np.errstate(invalid="ignore", over="ignore"):
            # G = gc - L gh and const = c_rest - L (h_rest - level), rounded outward (L >= 0)
            G_lo = down(gc.lo - up(L[..., None] * gh_hi))
            G_hi = up(gc.hi - down(L[..., None] * gh_lo))
            const_lo = down(c_rest.lo - up(L * h_shift.hi))
            low = down(const_lo - _mag_dot_up(G_lo, G_hi, wv))
        best = np.maximum(best, np.where(np.isnan(low), -np.inf, low))
    lower = np.max(best, axis=2)  # (K, S): c >= max_v c_v
    ok = lower > margin if margin == 0 else lower >= margin
    decided = outside | ok
    all_out = outside.all(axis=1)
    proved = decided.all(axis=1) & ~all_out
    bound = np.where(proved, np.min(np.where(outside, np.inf, lower), axis=1), np.nan)
    axis = np.where(proved | all_out, -1, _split_axis(box, lo, hi, barrier))
    return proved, all_out, bound, axis, _children(E, cells, decided, outside, lower, axis, m)


def _hull_extent(cells: np.ndarray, mine: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Index ranges [lo, hi) per axis of the sub-boxes in ``mine`` (..., S) -> (..., n) each."""
    big = np.where(mine[..., None], cells, m)
    small = np.where(mine[..., None], cells, -1)
    return big.min(axis=-2), small.max(axis=-2) + 1


def _children(E: np.ndarray, cells: np.ndarray, decided: np.ndarray, outside: np.ndarray, lower: np.ndarray,
              axis: np.ndarray, m: int) -> Children:
    """The undecided boxes' two halves along ``axis``, each shrunk to the hull of its undecided sub-boxes.

    What a half holds outside its hull is cut into at most 2n slabs (below and above the hull along each
    axis in turn), each a block of decided sub-boxes: an outside piece when all of them are outside, else a
    proved piece with the smallest bound of its sub-boxes that are not.  Hull and slab edges are sub-box
    edges, so the halves' hulls and the pieces tile the box.  Rows: the undecided boxes (axis >= 0).
    """
    rows = np.flatnonzero(axis >= 0)
    J, n = len(rows), cells.shape[1]
    und, out, low = ~decided[rows], outside[rows], lower[rows]  # (J, S)
    upper = cells[:, axis[rows]].T >= m // 2  # (J, S): in the upper half along the split axis
    start = np.zeros((J, 2, n), dtype=int)  # each half's index range [start, stop) per axis
    stop = np.full((J, 2, n), m, dtype=int)
    start[np.arange(J), 1, axis[rows]] = m // 2
    stop[np.arange(J), 0, axis[rows]] = m // 2
    lo_idx, hi_idx = np.empty_like(start), np.empty_like(stop)  # each half's hull, set below
    keep = np.zeros((J, 2), dtype=bool)
    for h in (0, 1):
        mine = und & (upper == bool(h))
        keep[:, h] = mine.any(axis=1)
        a, b = _hull_extent(cells, mine, m)
        # A fully decided half gets the empty hull [stop, stop): its first slab is all of it, the rest are empty.
        lo_idx[:, h] = np.where(keep[:, h, None], a, stop[:, h])
        hi_idx[:, h] = np.where(keep[:, h, None], b, stop[:, h])
    # Slabs: for axis i in turn, the part of the current range below and above the hull along i.
    slabs = []
    cur_lo, cur_hi = start.copy(), stop.copy()
    for i in range(n):
        below_lo, below_hi = cur_lo.copy(), cur_hi.copy()
        below_hi[..., i] = np.minimum(lo_idx[..., i], cur_hi[..., i])
        above_lo, above_hi = cur_lo.copy(), cur_hi.copy()
        above_lo[..., i] = np.maximum(hi_idx[..., i], cur_lo[..., i])
        slabs += [(below_lo, below_hi), (above_lo, above_hi)]
        cur_lo[..., i] = np.maximum(cur_lo[..., i], lo_idx[..., i])
        cur_hi[..., i] = np.minimum(cur_hi[..., i], hi_idx[..., i])
    slo = np.stack([s_[0] for s_ in slabs], axis=2).reshape(J, 4 * n, n)  # (J, 2 halves x 2n slabs, n)
    shi = np.stack([s_[1] for s_ in slabs], axis=2).reshape(J, 4 * n, n)
    nonempty = np.all(shi > slo, axis=2)  # (J, Q)
    member = np.all((cells[None, None] >= slo[:, :, None]) & (cells[None, None] < shi[:, :, None]), axis=3)  # (J, Q, S)
    all_out = np.all(~member | out[:, None], axis=2)
    bound = np.min(np.where(member & ~out[:, None], low[:, None], np.inf), axis=2)
    Er = E[rows]  # (J, n, m + 1)
    ax = np.arange(n)
    jj = np.arange(J)[:, None]
    clo = np.stack([Er[jj, ax, np.minimum(lo_idx[:, h], m)] for h in (0, 1)], axis=1)  # (J, 2, n)
    chi = np.stack([Er[jj, ax, np.clip(hi_idx[:, h], 0, m)] for h in (0, 1)], axis=1)
    qj, qq = np.nonzero(nonempty)
    boxes = np.stack([Er[qj[:, None], ax, slo[qj, qq]], Er[qj[:, None], ax, shi[qj, qq]]], axis=1)  # (P, 2, n)
    is_out = all_out[qj, qq]
    return Children(index=rows, lo=clo, hi=chi, keep=keep, proved=boxes[~is_out], proved_bound=bound[qj, qq][~is_out],
                    outside=boxes[is_out])


def _split_axis(box: dict, lo: np.ndarray, hi: np.ndarray, barrier) -> np.ndarray:
    r = 0.5 * (hi - lo)
    with np.errstate(invalid="ignore", over="ignore"):
        spread = np.max(box["hess_c_v"].hi - box["hess_c_v"].lo, axis=1) + (box["hess_h_theta"].hi - box["hess_h_theta"].lo)
        score = np.einsum("kij,ki,kj->ki", np.nan_to_num(spread, nan=np.inf, posinf=np.finfo(float).max), r, r)
    rel = r / (barrier.system.hi - barrier.system.lo)
    score = np.where(rel >= SPLIT_ASPECT * rel.max(axis=1, keepdims=True), np.nan_to_num(score), -1.0)
    return np.where(score.max(axis=1) > 0, np.argmax(score, axis=1), -1)

