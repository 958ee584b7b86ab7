"""Linear bound propagation (forward, CROWN-style) of h_theta = h - N^2 and its condition over K boxes at once.

Every quantity q of a box B = [lo, hi] is held as two affine functions of dx = x - mid,

    gl . dx + rl  <=  q(x)  <=  gu . dx + ru     for every x in B,

with float coefficients and constants (``Form``).  The network is propagated with the
activations' linear relaxations (``Activation.linear_relaxation``) for the value and,
in forward mode, for its Jacobian (sigma'(W z + b) times W J: McCormick envelopes of the
products); the system's h, grad h and f + g v enter as first-order Taylor (mean-value)
forms from their interval bounds; N J_N, N^2 and grad h_theta . F_v are relaxed the same
way.  Each intermediate range is the intersection of its form's range with the natural
interval enclosure, so the relaxations are never built on worse ranges than intervals.

Soundness in floating point: a coefficient computed in float differs from the exact
combination by at most an error E that is bounded explicitly (gamma_k times the sum of
magnitudes); E . rad is subtracted from the lower constant and added to the upper one,
so the stored floats themselves define valid bounds.  Constants are rounded outward.
A NaN or an infinite coefficient makes that side unbounded (never a claim).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pcbf_verify.interval import Interval, cos, div, idot, intersect, inv, linear, mul, sin, sq, sub
from pcbf_verify.interval import add as iadd
from pcbf_verify.interval import neg as ineg
from pcbf_verify.interval import scale as iscale
from pcbf_verify.ops.activations import chord_relaxation
from pcbf_verify.ops.network import features_interval, layer_plan

_U = 2.0**-53
_EPS = 2.0**-52
_TINY = 2.0**-1021
GAP_FROM_BAND = True


def _down(x):
    with np.errstate(invalid="ignore", over="ignore"):
        return x - (np.abs(x) * _EPS + 2.0**-1074)


def _up(x):
    with np.errstate(invalid="ignore", over="ignore"):
        return x + (np.abs(x) * _EPS + 2.0**-1074)


@dataclass
class Form:
    """Lower and upper affine bounds of an array quantity of shape (K, *S): coefficients (K, n, *S)."""

    gl: np.ndarray
    rl: np.ndarray
    gu: np.ndarray
    ru: np.ndarray

    def __post_init__(self):
        # A side with a NaN or infinite coefficient, or a NaN constant, claims nothing.
        with np.errstate(invalid="ignore"):
            bad_l = ~np.all(np.isfinite(self.gl), axis=1) | np.isnan(self.rl) | (self.rl == np.inf)
            bad_u = ~np.all(np.isfinite(self.gu), axis=1) | np.isnan(self.ru) | (self.ru == -np.inf)
        if bad_l.any():
            self.gl = np.where(bad_l[:, None], 0.0, self.gl)
            self.rl = np.where(bad_l, -np.inf, self.rl)
        if bad_u.any():
            self.gu = np.where(bad_u[:, None], 0.0, self.gu)
            self.ru = np.where(bad_u, np.inf, self.ru)

    @property
    def shape(self) -> tuple:
        return self.rl.shape

    def __getitem__(self, key) -> Form:
        """Index the quantity axes (not K or the coefficient axis): ``form[..., 0]``."""
        key = key if isinstance(key, tuple) else (key,)
        return Form(self.gl[(slice(None), slice(None), *key)], self.rl[(slice(None), *key)],
                    self.gu[(slice(None), slice(None), *key)], self.ru[(slice(None), *key)])

    def expand(self, axis: int) -> Form:
        """Insert a quantity axis of length 1 at ``axis`` (0 = first quantity axis)."""
        return Form(np.expand_dims(self.gl, axis + 2), np.expand_dims(self.rl, axis + 1),
                    np.expand_dims(self.gu, axis + 2), np.expand_dims(self.ru, axis + 1))

    def broadcast(self, shape: tuple) -> Form:
        """The quantity broadcast to (K, *shape)."""
        K, n = self.gl.shape[:2]
        return Form(np.broadcast_to(self.gl, (K, n, *shape)), np.broadcast_to(self.rl, (K, *shape)),
                    np.broadcast_to(self.gu, (K, n, *shape)), np.broadcast_to(self.ru, (K, *shape)))


def _rad_b(rad: np.ndarray, ndim: int) -> np.ndarray:
    """rad (K, n) shaped to broadcast against coefficients with ``ndim`` dimensions."""
    return rad.reshape(rad.shape + (1,) * (ndim - 2))


def _updot(A: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """An upper bound of sum_i A_i rad_i over the coefficient axis, for A, rad >= 0."""
    n = A.shape[1]
    g = (n + 4) * 2 * _U
    with np.errstate(invalid="ignore", over="ignore"):
        s = np.einsum("kn...,kn->k...", A, rad)
        return _up(s * (1 + g) + (n + 1) * _TINY)


def _finish(gl, rl, gu, ru, el, eu, rad) -> Form:
    """The form whose float coefficients gl, gu carry coefficient errors el, eu (>= 0): constants widened."""
    with np.errstate(invalid="ignore", over="ignore"):
        rl = _down(rl - _updot(el, rad))
        ru = _up(ru + _updot(eu, rad))
    return Form(gl, rl, gu, ru)


def bounds(form: Form, rad: np.ndarray) -> Interval:
    """The range of the form's two sides over the box: [min lower, max upper]."""
    with np.errstate(invalid="ignore", over="ignore"):
        lo = _down(form.rl - _updot(np.abs(form.gl), rad))
        hi = _up(form.ru + _updot(np.abs(form.gu), rad))
    return Interval(lo, hi)


def constant(iv: Interval, K: int, n: int) -> Form:
    """A quantity known only by its interval enclosure (K, *S)."""
    shape = np.broadcast_shapes(iv.lo.shape, iv.hi.shape)
    zeros = np.zeros((K, n, *shape[1:]))
    return Form(zeros, np.broadcast_to(iv.lo, shape).copy(), zeros, np.broadcast_to(iv.hi, shape).copy())


def add(a: Form, b: Form, rad: np.ndarray) -> Form:
    """a + b."""
    with np.errstate(invalid="ignore", over="ignore"):
        gl, gu = a.gl + b.gl, a.gu + b.gu
        rl, ru = _down(a.rl + b.rl), _up(a.ru + b.ru)
    return _finish(gl, rl, gu, ru, 2 * _U * np.abs(gl), 2 * _U * np.abs(gu), rad)


def shift(a: Form, c: Interval) -> Form:
    """a + c for an interval constant c."""
    with np.errstate(invalid="ignore", over="ignore"):
        return Form(a.gl, _down(a.rl + c.lo), a.gu, _up(a.ru + c.hi))


def _scaled(a: Form, lam: np.ndarray, lower: bool, rad: np.ndarray):
    """(g, r) of one side of lam * a for float multipliers lam (broadcast to a's quantity shape)."""
    lam = np.broadcast_to(lam, a.shape)
    pos = lam >= 0
    src_g = np.where(pos[:, None], a.gl, a.gu) if lower else np.where(pos[:, None], a.gu, a.gl)
    src_r = np.where(pos, a.rl, a.ru) if lower else np.where(pos, a.ru, a.rl)
    with np.errstate(invalid="ignore", over="ignore"):
        g = lam[:, None] * src_g
        r = np.where(lam == 0, 0.0, lam * src_r)  # 0 * q is 0 for every real q, even with an unbounded side
        err = _updot(2 * _U * np.abs(g) + _TINY, rad)  # one rounding (or an underflow) per product
        r = _down(r - err) if lower else _up(r + err)
    return g, r


def scale(a: Form, lam: np.ndarray, rad: np.ndarray) -> Form:
    """lam * a for float multipliers lam (elementwise)."""
    gl, rl = _scaled(a, lam, True, rad)
    gu, ru = _scaled(a, lam, False, rad)
    return Form(gl, rl, gu, ru)


def _dot_err(v: np.ndarray, mag: np.ndarray, terms: int, lower: bool) -> np.ndarray:
    """A rigorous side of a float dot product v whose exact value is within gamma (terms) * mag of it."""
    g = (terms + 8) * 2 * _U
    with np.errstate(invalid="ignore", over="ignore"):
        e = mag * g * (1 + g) + (terms + 2) * _TINY
        return _down(v - e) if lower else _up(v + e)


def affine(a: Form, W: np.ndarray, b: np.ndarray | None, rad: np.ndarray) -> Form:
    """a @ W.T (+ b) over the last quantity axis; W (out, in) float, b float or None."""
    W = np.asarray(W, dtype=float)
    d = W.shape[1]
    Wp, Wn = np.maximum(W, 0.0), np.minimum(W, 0.0)
    absW = np.abs(W)
    with np.errstate(invalid="ignore", over="ignore"):
        gl = a.gl @ Wp.T + a.gu @ Wn.T
        gu = a.gu @ Wp.T + a.gl @ Wn.T
        err = (np.maximum(np.abs(a.gl), np.abs(a.gu)) @ absW.T) * ((2 * d + 8) * 2 * _U) * (1 + 1e-10) + (2 * d + 2) * _TINY
        rl = a.rl @ Wp.T + a.ru @ Wn.T
        ru = a.ru @ Wp.T + a.rl @ Wn.T
        mag_l = np.abs(a.rl) @ Wp.T + np.abs(a.ru) @ (-Wn).T
        mag_u = np.abs(a.ru) @ Wp.T + np.abs(a.rl) @ (-Wn).T
        if b is not None:
            rl, ru = rl + b, ru + b
            mag_l, mag_u = mag_l + np.abs(b), mag_u + np.abs(b)
        rl = _dot_err(rl, mag_l, 2 * d + 1, True)
        ru = _dot_err(ru, mag_u, 2 * d + 1, False)
    return _finish(gl, rl, gu, ru, err, err, rad)


def total(a: Form, axis: int, rad: np.ndarray) -> Form:
    """The sum over quantity axis ``axis`` (counted without K)."""
    k = a.rl.shape[axis + 1]
    with np.errstate(invalid="ignore", over="ignore"):
        gl, gu = np.sum(a.gl, axis=axis + 2), np.sum(a.gu, axis=axis + 2)
        g = (k + 4) * 2 * _U
        el = np.sum(np.abs(a.gl), axis=axis + 2) * g * (1 + g) + _TINY
        eu = np.sum(np.abs(a.gu), axis=axis + 2) * g * (1 + g) + _TINY
        rl = _dot_err(np.sum(a.rl, axis=axis + 1), np.sum(np.abs(a.rl), axis=axis + 1), k, True)
        ru = _dot_err(np.sum(a.ru, axis=axis + 1), np.sum(np.abs(a.ru), axis=axis + 1), k, False)
    return _finish(gl, rl, gu, ru, el, eu, rad)


def relax(a: Form, A: Interval, enclose, rad: np.ndarray) -> Form:
    """psi(a) from a's form and its range A, with psi's parallel-chord relaxation on A."""
    slope, b_lo, b_hi = chord_relaxation(enclose, A.lo, A.hi)
    gl, rl = _scaled(a, slope, True, rad)
    gu, ru = _scaled(a, slope, False, rad)
    with np.errstate(invalid="ignore", over="ignore"):
        return Form(gl, _down(rl + b_lo), gu, _up(ru + b_hi))


def _centre(a: Form, A: Interval) -> np.ndarray:
    c = 0.5 * (a.rl + a.ru)
    c = np.where(np.isfinite(c), c, 0.5 * (A.lo + A.hi))
    return np.minimum(np.maximum(np.nan_to_num(c), A.lo), A.hi)


def product(a: Form, b: Form, A: Interval, B: Interval, rad: np.ndarray) -> Form:
    """a * b by McCormick envelopes on the ranges A of a and B of b (same quantity shape)."""
    al, au, bl, bu = A.lo, A.hi, B.lo, B.hi
    finite = np.isfinite(al) & np.isfinite(au) & np.isfinite(bl) & np.isfinite(bu)
    al, au, bl, bu = (np.where(finite, v, 0.0) for v in (al, au, bl, bu))
    ac, bc = _centre(a, A), _centre(b, B)
    # Lower planes: bl a + al b - al bl  or  bu a + au b - au bu; upper: bu a + al b - al bu  or  bl a + au b - au bl.
    # Pick per element the plane that is better at the forms' centre (either is valid everywhere on A x B).
    first_lo = (bl - bu) * ac + (al - au) * bc + au * bu - al * bl >= 0
    first_hi = (bu - bl) * ac + (al - au) * bc - al * bu + au * bl <= 0
    lam_l, mu_l = np.where(first_lo, bl, bu), np.where(first_lo, al, au)
    lam_u, mu_u = np.where(first_hi, bu, bl), np.where(first_hi, al, au)
    g1, r1 = _scaled(a, lam_l, True, rad)
    g2, r2 = _scaled(b, mu_l, True, rad)
    g3, r3 = _scaled(a, lam_u, False, rad)
    g4, r4 = _scaled(b, mu_u, False, rad)
    nu_l = ineg(mul(Interval(mu_l), Interval(lam_l))).lo
    nu_u = ineg(mul(Interval(mu_u), Interval(lam_u))).hi
    with np.errstate(invalid="ignore", over="ignore"):
        gl, gu = g1 + g2, g3 + g4
        rl = _down(_down(r1 + r2) + nu_l)
        ru = _up(_up(r3 + r4) + nu_u)
    out = _finish(gl, rl, gu, ru, 2 * _U * np.abs(gl), 2 * _U * np.abs(gu), rad)
    if not finite.all():
        fallback = constant(mul(A, B), a.gl.shape[0], a.gl.shape[1])
        out = Form(np.where(finite[:, None], out.gl, 0.0), np.where(finite, out.rl, fallback.rl),
                   np.where(finite[:, None], out.gu, 0.0), np.where(finite, out.ru, fallback.ru))
    return out


def _band(form: Form, rad: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", over="ignore"):
        return (form.ru - form.rl) + _updot(np.abs(form.gu - form.gl), rad)


def _narrower(x: Form, y: Form, rad: np.ndarray) -> Form:
    """Per element, whichever of two valid forms of the same quantity has the narrower band over the box."""
    bx, by = _band(x, rad), _band(y, rad)
    take = ~(by < bx)  # NaN bands keep x
    return Form(np.where(take[:, None], x.gl, y.gl), np.where(take, x.rl, y.rl),
                np.where(take[:, None], x.gu, y.gu), np.where(take, x.ru, y.ru))


def square(a: Form, A: Interval, rad: np.ndarray) -> Form:
    """a^2: a tangent below (at the form's centre), the chord of A above."""
    finite = np.isfinite(A.lo) & np.isfinite(A.hi)
    lo, hi = np.where(finite, A.lo, 0.0), np.where(finite, A.hi, 0.0)
    t = _centre(a, Interval(lo, hi))
    # (a - t)^2 >= 0:  a^2 >= 2 t a - t^2.
    gl, rl = _scaled(a, 2.0 * t, True, rad)
    rl = _down(rl - sq(Interval(t)).hi)
    # Convex: on [lo, hi], a^2 - s a is largest at an end, for the float slope s.
    s = lo + hi
    S = Interval(s)
    ends = np.maximum(sub(sq(Interval(lo)), mul(S, Interval(lo))).hi, sub(sq(Interval(hi)), mul(S, Interval(hi))).hi)
    gu, ru = _scaled(a, s, False, rad)
    with np.errstate(invalid="ignore", over="ignore"):
        ru = _up(ru + ends)
    whole = sq(A)
    return Form(np.where(finite[:, None], gl, 0.0), np.where(finite, rl, whole.lo),
                np.where(finite[:, None], gu, 0.0), np.where(finite, ru, whole.hi))


def tighten(form: Form, natural: Interval, rad: np.ndarray) -> Interval:
    """The range of a quantity: its form's range intersected with its natural interval enclosure."""
    return intersect(bounds(form, rad), natural)


# ---------------------------------------------------------------- the barrier


def box_frame(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box centres mid (inside the box) and radii rad >= |x - mid| for every x in the box."""
    mid = np.minimum(np.maximum(0.5 * lo + 0.5 * hi, lo), hi)
    rad = np.maximum(_up(hi - mid), _up(mid - lo))
    return mid, np.maximum(rad, 0.0)


def _sin_cos(Y: Interval):
    return sin(Y), cos(Y)


def _cos_msin(Y: Interval):
    return cos(Y), ineg(sin(Y))


def features_forms(lo, hi, center, scale, periodic) -> tuple[Form, Form, Interval, Interval, np.ndarray]:
    """Forms of the network input z (K, d) and of dz/dx (K, n, d), their natural ranges, and rad."""
    K, n = lo.shape
    mid, rad = box_frame(lo, hi)
    z_iv, J_iv = features_interval(lo, hi, center, scale, periodic, 1)
    d = z_iv.lo.shape[1]
    zg_l, zg_u = np.zeros((K, n, d)), np.zeros((K, n, d))
    z_rl, z_ru = np.zeros((K, d)), np.zeros((K, d))
    Jg_l, Jg_u = np.zeros((K, n, n, d)), np.zeros((K, n, n, d))
    J_rl, J_ru = np.zeros((K, n, d)), np.zeros((K, n, d))
    j = 0
    for i, p in enumerate(periodic):
        xi = Form(np.eye(n)[None, :, i:i + 1].repeat(K, 0), mid[:, i:i + 1], np.eye(n)[None, :, i:i + 1].repeat(K, 0), mid[:, i:i + 1])
        Xi = Interval(lo[:, i:i + 1], hi[:, i:i + 1])
        if p:
            parts = [(j, relax(xi, Xi, _sin_cos, rad)), (j + 1, relax(xi, Xi, _cos_msin, rad))]
            jac = [(j, relax(xi, Xi, _cos_msin, rad)),
                   (j + 1, relax(xi, Xi, lambda Y: tuple(ineg(v) for v in _sin_cos(Y)), rad))]
            for col, f in parts:
                zg_l[:, :, col], z_rl[:, col], zg_u[:, :, col], z_ru[:, col] = f.gl[:, :, 0], f.rl[:, 0], f.gu[:, :, 0], f.ru[:, 0]
            for col, f in jac:
                Jg_l[:, :, i, col], J_rl[:, i, col] = f.gl[:, :, 0], f.rl[:, 0]
                Jg_u[:, :, i, col], J_ru[:, i, col] = f.gu[:, :, 0], f.ru[:, 0]
            j += 2
        else:
            s = float(scale[i])
            g = 1.0 / s
            C = div(sub(Interval(mid[:, i]), Interval(float(center[i]))), Interval(s))
            err = _updot(np.full((K, 1), 2 * _U * abs(g) + _TINY), rad[:, i:i + 1])  # |fl(1/s) - 1/s| rad_i
            zg_l[:, i, j] = zg_u[:, i, j] = g
            z_rl[:, j], z_ru[:, j] = _down(C.lo - err), _up(C.hi + err)
            D = inv(Interval(s))
            J_rl[:, i, j], J_ru[:, i, j] = D.lo, D.hi
            j += 1
    return Form(zg_l, z_rl, zg_u, z_ru), Form(Jg_l, J_rl, Jg_u, J_ru), z_iv, J_iv, rad


def _broadcast_iv(iv: Interval, shape: tuple) -> Interval:
    return Interval(np.broadcast_to(iv.lo, shape), np.broadcast_to(iv.hi, shape))


def network_forms(zf: Form, Jf: Form, z_iv: Interval, J_iv: Interval, weights, activation: str, rad: np.ndarray,
                  output: str = "linear"):
    """Forms and ranges of N (K,) and of its gradient J_N (K, n), layer by layer (forward mode)."""
    hidden, last = layer_plan(weights, activation, output)
    for W, b, act in hidden:

        def value(Y, act=act):
            return act.interval(Y, 1)[0:2]

        def slope(Y, act=act):
            return act.interval(Y, 2)[1:3]

        Yf = affine(zf, W, b, rad)
        Y = tighten(Yf, linear(z_iv, W, b), rad)
        JYf = affine(Jf, W, None, rad)
        JY = tighten(JYf, linear(J_iv, W), rad)
        S0, S1 = act.interval(Y, 1)
        zf = relax(Yf, Y, value, rad)
        z_iv = tighten(zf, S0, rad)
        Df = relax(Yf, Y, slope, rad)
        D = tighten(Df, S1, rad)
        shape = JY.lo.shape
        Db = _broadcast_iv(Interval(D.lo[:, None, :], D.hi[:, None, :]), shape)
        Jf = product(Df.expand(0).broadcast(shape[1:]), JYf, Db, JY, rad)
        J_iv = tighten(Jf, mul(Db, JY), rad)
    W, b = last
    Nf = affine(zf, W, b, rad)[..., 0]
    N = tighten(Nf, linear(z_iv, W, b)[:, 0], rad)
    JNf = affine(Jf, W, None, rad)[..., 0]
    JN = tighten(JNf, linear(J_iv, W)[:, :, 0], rad)
    return Nf, N, JNf, JN


def taylor_form(at_mid: Interval, jac: Interval, rad: np.ndarray, natural: Interval | None = None) -> Form:
    """q(x) in q(mid) + G dx with G in jac (K, *S, n): the mean-value form as lines of slope mid(jac).

    With ``natural`` (q's enclosure over the box), each element keeps whichever of the two
    (the mean-value lines or the constant enclosure) leaves the narrower band.
    """
    g = 0.5 * jac.lo + 0.5 * jac.hi
    g = np.where(np.isfinite(g), g, 0.0)
    r = np.maximum(_up(jac.hi - g), _up(g - jac.lo))  # |G - g| <= r (inf where jac is unbounded)
    g, r = np.moveaxis(g, -1, 1), np.moveaxis(r, -1, 1)
    out = _finish(g, at_mid.lo, g.copy(), at_mid.hi, r, r, rad)
    if natural is None:
        return out
    flat = natural.hi - natural.lo <= out.ru - out.rl
    return Form(np.where(flat[:, None], 0.0, out.gl), np.where(flat, natural.lo, out.rl),
                np.where(flat[:, None], 0.0, out.gu), np.where(flat, natural.hi, out.ru))


@dataclass
class LinearBounds:
    """Linear bounds of h_theta (K,) and c_v (K, k) over boxes: ranges, forms, and the box frame."""

    h_theta: Interval
    c_v: Interval
    h_form: Form
    c_form: Form
    rad: np.ndarray

    def c_lower_in_set(self, level: float) -> tuple[np.ndarray, np.ndarray]:
        """A lower bound of c on {x in box: h_theta(x) >= level} (K,), and the slopes of its best line (K, n).

        For lam >= 0, c_v >= c_v - lam (h_theta - level) there; with both as lines the bound
        is concave piecewise linear in lam, so its maximum is at 0 or a ratio of slopes: all are tried.
        """
        c, h, rad = self.c_form, self.h_form.expand(0).broadcast(self.c_form.shape[1:]), self.rad
        K, n = rad.shape
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = c.gl / h.gu  # (K, n, k)
        candidates = [np.zeros(c.shape)] + [np.where(np.isfinite(ratios[:, i]) & (ratios[:, i] > 0), ratios[:, i], 0.0)
                                            for i in range(n)]
        best = np.full(K, -np.inf)
        best_g = np.zeros((K, n))
        rows = np.arange(K)
        band = np.abs(c.gu - c.gl)  # (K, n, k): how far apart the two sides of c_v tilt along each axis
        hband = np.abs(h.gu - h.gl)
        for lam in candidates:
            gs, rs = _scaled(h, -lam, True, rad)
            with np.errstate(invalid="ignore", over="ignore"):
                g = c.gl + gs
                r = _down(_down(c.rl + rs) + mul(Interval(lam), Interval(np.float64(level))).lo)
                low = _down(r - _updot(np.abs(g) * (1 + 4 * _U) + _TINY, rad))  # (K, k)
            low = np.where(np.isnan(low), -np.inf, low)
            v = np.argmax(low, axis=1)
            better = low[rows, v] > best
            best = np.where(better, low[rows, v], best)
            gap = band[rows, :, v] + lam[rows, v][:, None] * hband[rows, :, v]
            best_g = np.where(better[:, None], gap if GAP_FROM_BAND else g[rows, :, v], best_g)
        return best, best_g


def barrier_linear_bounds(lo, hi, form, sys_box: dict, sys_mid: dict, gamma: float,
                          sys_forms: dict | None = None) -> LinearBounds:
    """Linear bounds of h_theta = h - N^2 and c_v over boxes (K, n) for a network form (weights, activation,
    center, scale, periodic) and the system's interval bounds over the boxes (order 2 when smooth, else 1)
    and at their centres (order 1).  ``sys_forms`` (pcbf_verify.ops.graph_forms.system_forms) adds linear forms
    of h, grad h and F from the system's graph; per element the narrower of them and the mean-value form is used."""
    zf, Jf, z_iv, J_iv, rad = features_forms(lo, hi, form.center, form.scale, form.periodic)
    K, n = rad.shape
    Nf, N, JNf, JN = network_forms(zf, Jf, z_iv, J_iv, form.weights, form.activation, rad, form.output)
    h_iv, gh_iv, F_iv = sys_box["h"], sys_box["grad_h"], sys_box["F"]
    if sys_forms is not None and "hess_h" in sys_forms and "hess_h" in sys_box:
        sys_box = {**sys_box, "hess_h": intersect(sys_box["hess_h"], sys_forms["hess_h"]),
                   "JF": intersect(sys_box["JF"], sys_forms["JF"])}
    if "hess_h" in sys_box:
        h_f = taylor_form(sys_mid["h"], gh_iv, rad, h_iv)
        gh_f = taylor_form(sys_mid["grad_h"], sys_box["hess_h"], rad, gh_iv)
        F_f = taylor_form(sys_mid["F"], sys_box["JF"], rad, F_iv)
    else:
        # A non-smooth system (|.|, min, max): no mean-value form is claimed, only the enclosures themselves.
        h_f, gh_f, F_f = constant(h_iv, K, n), constant(gh_iv, K, n), constant(F_iv, K, n)
    if sys_forms is not None:
        h_f = _narrower(h_f, sys_forms["h"][0], rad)
        gh_f = _narrower(gh_f, sys_forms["grad_h"][0], rad)
        F_f = _narrower(F_f, sys_forms["F"][0], rad)
        h_iv = intersect(h_iv, sys_forms["h"][1])
        gh_iv = intersect(gh_iv, sys_forms["grad_h"][1])
        F_iv = intersect(F_iv, sys_forms["F"][1])
    h_r, gh_r, F_r = tighten(h_f, h_iv, rad), tighten(gh_f, gh_iv, rad), tighten(F_f, F_iv, rad)
    P = product(Nf.expand(0).broadcast((n,)), JNf, _broadcast_iv(Interval(N.lo[:, None], N.hi[:, None]), JN.lo.shape),
                JN, rad)
    NJ = mul(Interval(N.lo[:, None], N.hi[:, None]), JN)
    grad_f = add(gh_f, scale(P, np.float64(-2.0), rad), rad)
    grad = tighten(grad_f, sub(gh_r, iadd(NJ, NJ)), rad)
    h_theta_f = add(h_f, scale(square(Nf, N, rad), np.float64(-1.0), rad), rad)
    h_theta = tighten(h_theta_f, sub(h_r, sq(N)), rad)
    k = F_iv.lo.shape[1]
    G = _broadcast_iv(Interval(grad.lo[:, None, :], grad.hi[:, None, :]), (K, k, n))
    terms = product(grad_f.expand(0).broadcast((k, n)), F_f, G, F_r, rad)
    c_f = add(total(terms, 1, rad), scale(h_theta_f.expand(0).broadcast((k,)), np.float64(gamma), rad), rad)
    natural = iadd(idot(G, F_r, axis=-1), iscale(h_theta, float(gamma))[:, None])
    c_v = tighten(c_f, natural, rad)
    return LinearBounds(h_theta=h_theta, c_v=c_v, h_form=h_theta_f, c_form=c_f, rad=rad)
