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

from pcbf_verify.bounds import mean_value
from pcbf_verify.interval import Interval, add, down, idot, intersect, isum, mul, scale, sub, up

MAX_SUBBOXES = 64  # sub-boxes per box: 8^2, 4^3, 2^6; above 6 states the form is not used
MAX_FOURTH_ORDER_DIM = 3  # up to here the Hessians over a box are also bounded by their mean-value forms
_LAMBDA_SCALES = (0.5, 1.0, 2.0)
SPLIT_ASPECT = 0.1  # the split rule below only picks sides at least this fraction of the widest (scaled) side


def subdivisions(n: int) -> int:
    """Sub-boxes per axis for n states (0: the form is not used)."""
    for m in range(8, 1, -1):
        if m**n <= MAX_SUBBOXES:
            return m
    return 0


def available(barrier) -> bool:
    """Whether the barrier gives third-order enclosures (a network barrier on a smooth system) and n allows it."""
    return (hasattr(barrier, "has_third_order") and subdivisions(barrier.system.n) > 0
            and barrier.has_third_order())


def _edges(lo: np.ndarray, hi: np.ndarray, mid: np.ndarray, m: int) -> np.ndarray:
    """Sub-box edges in y = x - mid (K, n, m + 1): the outer ones rounded outward, shared ones exact floats."""
    ylo = down(lo - mid)
    yhi = up(hi - mid)
    t = np.linspace(0.0, 1.0, m + 1)
    E = ylo[:, :, None] + (yhi - ylo)[:, :, None] * t
    E[:, :, 0], E[:, :, -1] = ylo, yhi
    return np.maximum.accumulate(E, axis=2)  # monotone even after rounding, so the sub-boxes cover [ylo, yhi]


def _quadratic(yc: np.ndarray, U: Interval, M: Interval) -> tuple[Interval, Interval]:
    """y^T M y / 2 on sub-boxes y = yc + u, u in U, centred: (constant part, slope M yc of the part linear in u).

    y^T M y / 2 = yc^T M yc / 2 + (M yc) . u + u^T M u / 2 for a symmetric M; each part is enclosed for every
    M in the interval matrix.  yc, U: (K, S, n); M: (K, n, n), or (K, k, n, n) per vertex (then k after S).
    """
    Yc = Interval(yc)
    if M.lo.ndim == 4:
        Yc, U, M = Yc[:, :, None, :], U[:, :, None, :], M[:, None]  # (K, S, 1, n) and (K, 1, k, n, n)
    else:
        M = M[:, None]  # (K, 1, n, n)
    slope = isum(mul(M, Yc[..., None, :]), -1)  # (.., n): sum_j M_ij yc_j
    centre = idot(slope, Yc, -1)
    spread = isum(isum(mul(M, mul(U[..., :, None], U[..., None, :])), -1), -1)
    return scale(add(centre, spread), 0.5), slope


def _linear_min(G: Interval, Y: Interval) -> np.ndarray:
    """Lower bound of G . y over y in Y (sum over the last axis; G broadcast against Y)."""
    return isum(mul(G, Y), -1).lo


CHUNK_ELEMENTS = 2_000_000  # boxes per chunk x n^3 x widest layer: the third derivatives' arrays stay ~100 MB


def decide_second_order(barrier, lo: np.ndarray, hi: np.ndarray, margin: float, level: float, fourth: bool = False):
    """Return (proved, outside, bound, axis) for boxes (K, n) by the quadratic models (see the module docstring).

    ``bound`` is the smallest proved lower bound of c over the box's proved sub-boxes (NaN where not proved);
    ``axis`` the side to split an undecided box along: the one whose Hessian spread adds most to the models'
    error, sum_j width(M)_ij r_i r_j over c_v and h_theta (on the committed pendulum 3 336 boxes against 4 334
    with the linear bounds' gap rule; -1 where decided).
    ``fourth`` also bounds the Hessians over each box by their mean-value forms (fourth derivatives; up to
    MAX_FOURTH_ORDER_DIM states): on the committed models 5-11 % fewer boxes for about 2.5-3 times the time.
    Boxes go in chunks, so the derivative tensors (K x n^3 or n^4 per neuron) stay bounded in memory.
    """
    K, n = lo.shape
    fourth = fourth and fourth_available(barrier)
    width = max((W.shape[0] for W, _ in barrier.network_form().weights), default=1)
    chunk = max(1, CHUNK_ELEMENTS // (n ** (4 if fourth else 3) * width))
    parts = [_decide(barrier, lo[i:i + chunk], hi[i:i + chunk], margin, level, fourth) for i in range(0, K, chunk)]
    if not parts:
        return np.zeros(0, bool), np.zeros(0, bool), np.zeros(0), np.zeros(0, int)
    return tuple(np.concatenate([p[j] for p in parts]) for j in range(4))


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
    E = _edges(lo, hi, mid, m)
    cells = np.array(list(itertools.product(range(m), repeat=n)))  # (S, n)
    axes = np.arange(n)
    a, b = E[:, axes, cells], E[:, axes, cells + 1]  # (K, S, n)
    yc = np.minimum(np.maximum(0.5 * (a + b), a), b)
    U = Interval(down(a - yc), up(b - yc))  # u = y - yc on each sub-box
    # Each model is  value + slope . u  on a sub-box: value = f0 + g . yc + (quadratic), slope = g + M yc.
    qh, sh = _quadratic(yc, U, box["hess_h_theta"])
    g_h = at["grad"][:, None, :]  # (K, 1, n)
    h_rest = add(add(at["h_theta"][:, None], idot(g_h, Interval(yc), -1)), qh)  # (K, S)
    gh = add(g_h, sh)  # (K, S, n)
    h_hi = up(h_rest.hi + (-_linear_min(Interval(-gh.hi, -gh.lo), U)))
    outside = h_hi < level  # (K, S)
    # c_v on each sub-box: lower bounds on {h_theta >= level} by the Lagrangian
    qc, sc = _quadratic(yc, U, box["hess_c_v"])  # (K, S, k), (K, S, k, n)
    g_c = at["grad_c_v"][:, None, :, :]  # (K, 1, k, n)
    c_rest = add(add(at["c_v"][:, None, :], idot(g_c, Interval(yc[:, :, None, :]), -1)), qc)  # (K, S, k)
    gc = add(g_c, sc)  # (K, S, k, n)
    Uv = U[:, :, None, :]
    best = down(_linear_min(gc, Uv) + c_rest.lo)  # lam = 0
    mid_gc = 0.5 * (gc.lo + gc.hi)
    mid_gh = 0.5 * (gh.lo + gh.hi)[:, :, None, :]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratios = [mid_gc[..., i] / mid_gh[..., i] for i in range(n)]
        proj = np.sum(mid_gc * mid_gh, axis=-1) / np.sum(mid_gh * mid_gh, axis=-1)
    candidates = [*ratios, *(proj * f for f in _LAMBDA_SCALES)]
    h_shift = sub(h_rest, Interval(np.float64(level)))[:, :, None]  # (K, S, 1)
    for lam in candidates:
        L = Interval(np.where(np.isfinite(lam) & (lam > 0), lam, 0.0))  # (K, S, k)
        with np.errstate(invalid="ignore", over="ignore"):
            G = sub(gc, mul(L[..., None], Interval(gh.lo[:, :, None, :], gh.hi[:, :, None, :])))
            const = sub(c_rest, mul(L, h_shift))
            low = down(const.lo + _linear_min(G, Uv))
        best = np.maximum(best, np.where(np.isnan(low), -np.inf, low))
    lower = np.max(best, axis=2)  # (K, S): c >= max_v c_v
    ok = lower > margin if margin == 0 else lower >= margin
    decided = outside | ok
    all_out = outside.all(axis=1)
    proved = decided.all(axis=1) & ~all_out
    bound = np.where(proved, np.min(np.where(outside, np.inf, lower), axis=1), np.nan)
    return proved, all_out, bound, np.where(proved | all_out, -1, _split_axis(box, lo, hi, barrier))


def _split_axis(box: dict, lo: np.ndarray, hi: np.ndarray, barrier) -> np.ndarray:
    r = 0.5 * (hi - lo)
    with np.errstate(invalid="ignore", over="ignore"):
        spread = np.max(box["hess_c_v"].hi - box["hess_c_v"].lo, axis=1) + (box["hess_h_theta"].hi - box["hess_h_theta"].lo)
        score = np.einsum("kij,ki,kj->ki", np.nan_to_num(spread, nan=np.inf, posinf=np.finfo(float).max), r, r)
    rel = r / (barrier.system.hi - barrier.system.lo)
    score = np.where(rel >= SPLIT_ASPECT * rel.max(axis=1, keepdims=True), np.nan_to_num(score), -1.0)
    return np.where(score.max(axis=1) > 0, np.argmax(score, axis=1), -1)

