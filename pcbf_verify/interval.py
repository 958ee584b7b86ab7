"""Rigorous vectorized interval arithmetic: the interval form of every elementary operation.

Intervals are pairs of float64 arrays ``(lo, hi)``.  Every operation rounds outward:
the basic operations (+ - * / sqrt) are correctly rounded by IEEE 754, so one
``nextafter`` step away from the result covers the true value; transcendental
functions are widened by several ulps (plus a tiny absolute slack) to cover libm
error.  A NaN anywhere (a domain error, inf - inf, 0 * inf) becomes an unbounded
side, so nothing is ever claimed from an undefined value; so does a lower end of +inf
or an upper end of -inf, which no real number satisfies (it can only come from an
overflow, and 1/[inf, inf] would be a finite wrong [0, 0]).

``IntervalBackend`` plugs this arithmetic into the CasADi walker (``pcbf_verify.graph``);
``linear`` is the matrix product of the network layers in midpoint-radius form.
"""

from __future__ import annotations

import numpy as np

from pcbf_verify.graph import Program

_INF = np.inf
_MAX = np.finfo(float).max
_U = 2.0**-53  # unit roundoff of float64
_TINY = 2.0**-1021  # covers underflow of a product or a sum of a few terms
_ULPS = 8  # widening of transcendental results, in ulps
_ABS_TRIG = 1e-17  # absolute slack for sin/cos/tan near their zeros


# ---------------------------------------------------------------- rounding helpers


def _fix(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (lo, hi) with NaN sides, a lo of +inf and a hi of -inf made unbounded (NaN compares False)."""
    lo = np.where(lo < _INF, lo, -_INF)
    hi = np.where(hi > -_INF, hi, _INF)
    return lo, hi


_EPS = 2.0**-52
_DENORM = 2.0**-1074


def down(x: np.ndarray) -> np.ndarray:
    """Return a float at least one ulp below x (x - |x| 2^-52 - 2^-1074, cheaper than nextafter).

    |x| 2^-52 >= ulp(x), so the exact difference is at or below the float x - ulp(x) and
    rounding to nearest (monotone) cannot bring it back above; -inf and NaN become NaN or -inf.
    """
    with np.errstate(invalid="ignore", over="ignore"):
        return x - (np.abs(x) * _EPS + _DENORM)


def up(x: np.ndarray) -> np.ndarray:
    """Return a float at least one ulp above x (mirror of ``down``)."""
    with np.errstate(invalid="ignore", over="ignore"):
        return x + (np.abs(x) * _EPS + _DENORM)


def widen_down(x: np.ndarray, ulps: int = _ULPS, absolute: float = 0.0) -> np.ndarray:
    """Return x moved down by ``ulps`` ulps and ``absolute`` (for libm results)."""
    with np.errstate(invalid="ignore"):
        return down(x - ulps * np.spacing(np.abs(x)) - absolute - _TINY)


def widen_up(x: np.ndarray, ulps: int = _ULPS, absolute: float = 0.0) -> np.ndarray:
    """Return x moved up by ``ulps`` ulps and ``absolute`` (for libm results)."""
    with np.errstate(invalid="ignore"):
        return up(x + ulps * np.spacing(np.abs(x)) + absolute + _TINY)


class Interval:
    """A batch of intervals [lo, hi] (arrays of one shape, broadcastable)."""

    __slots__ = ("lo", "hi")

    def __init__(self, lo, hi=None):
        lo = np.asarray(lo, dtype=float)
        hi = lo if hi is None else np.asarray(hi, dtype=float)
        self.lo, self.hi = _fix(lo, hi)

    @classmethod
    def _own(cls, lo, hi) -> "Interval":
        """An interval of two fresh arrays that nothing else holds (the results of an operation), fixed in place.

        The same sides as ``Interval(lo, hi)`` (NaN and a lo of +inf become -inf, a hi of -inf becomes +inf), without
        the copies: the check is one reduction per side, and only a side that has something to fix is written.
        Anything but two distinct writable float arrays of one shape goes through the plain constructor.
        """
        if not (type(lo) is np.ndarray and type(hi) is np.ndarray and lo.ndim and lo.shape == hi.shape
                and lo.dtype == np.float64 and hi.dtype == np.float64 and lo.flags.writeable and hi.flags.writeable
                and lo.size and not np.shares_memory(lo, hi)):
            return cls(lo, hi)
        if not lo.max() < _INF:  # NaN propagates through max: any NaN or +inf fails the test
            lo[~(lo < _INF)] = -_INF
        if not hi.min() > -_INF:
            hi[~(hi > -_INF)] = _INF
        out = cls.__new__(cls)
        out.lo, out.hi = lo, hi
        return out

    def __repr__(self) -> str:
        return f"Interval(lo={self.lo!r}, hi={self.hi!r})"

    @property
    def shape(self) -> tuple[int, ...]:
        return np.broadcast_shapes(self.lo.shape, self.hi.shape)

    def width(self) -> np.ndarray:
        """Return hi - lo (rounded up)."""
        return up(self.hi - self.lo)

    def contains(self, x: np.ndarray) -> np.ndarray:
        """Return where lo <= x <= hi."""
        return (self.lo <= x) & (x <= self.hi)

    def __getitem__(self, key) -> "Interval":
        return Interval(np.broadcast_to(self.lo, self.shape)[key], np.broadcast_to(self.hi, self.shape)[key])

    def broadcast(self, shape: tuple[int, ...]) -> "Interval":
        return Interval(np.broadcast_to(self.lo, shape), np.broadcast_to(self.hi, shape))

    def __add__(self, o):
        return add(self, _as_interval(o))

    __radd__ = __add__

    def __sub__(self, o):
        return sub(self, _as_interval(o))

    def __rsub__(self, o):
        return sub(_as_interval(o), self)

    def __mul__(self, o):
        return mul(self, _as_interval(o))

    __rmul__ = __mul__

    def __neg__(self):
        return neg(self)


def _as_interval(a) -> Interval:
    return a if isinstance(a, Interval) else Interval(a)


def intersect(a: Interval, b: Interval) -> Interval:
    """Return the intersection of two enclosures of the same quantity."""
    return Interval(np.maximum(a.lo, b.lo), np.minimum(a.hi, b.hi))


def _unbounded_where(mask: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Interval:
    return Interval(np.where(mask, -_INF, lo), np.where(mask, _INF, hi))


# ---------------------------------------------------------------- elementary operations


def neg(a: Interval) -> Interval:
    """Return -a (exact)."""
    return Interval(-a.hi, -a.lo)


def add(a: Interval, b: Interval) -> Interval:
    """Return a + b, rounded outward."""
    with np.errstate(invalid="ignore", over="ignore"):
        return Interval._own(down(a.lo + b.lo), up(a.hi + b.hi))


def sub(a: Interval, b: Interval) -> Interval:
    """Return a - b, rounded outward."""
    with np.errstate(invalid="ignore", over="ignore"):
        return Interval._own(down(a.lo - b.hi), up(a.hi - b.lo))


def mul(a: Interval, b: Interval) -> Interval:
    """Return a * b, rounded outward; 0 * inf makes the result unbounded (never a claim)."""
    with np.errstate(invalid="ignore", over="ignore"):
        p1, p2, p3, p4 = a.lo * b.lo, a.lo * b.hi, a.hi * b.lo, a.hi * b.hi
        if not (type(p1) is np.ndarray and p1.ndim and p1.shape == p2.shape == p3.shape == p4.shape):
            # np.minimum propagates NaN, which _fix turns into an unbounded side.
            lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
            hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
            return Interval(down(lo), up(hi))
        # The same numbers as above, in the four products' own memory: min and max of the same four floats (NaN
        # propagating), then down and up as written there, x -+ (|x| 2^-52 + 2^-1074).
        lo = np.minimum(p1, p2)
        hi = np.maximum(p1, p2, out=p1)
        np.minimum(lo, p3, out=lo)
        np.minimum(lo, p4, out=lo)
        np.maximum(hi, p3, out=hi)
        np.maximum(hi, p4, out=hi)
        for x, t, sign in ((lo, p2, -1.0), (hi, p3, 1.0)):
            np.abs(x, out=t)
            t *= _EPS
            t += _DENORM
            if sign < 0:
                x -= t
            else:
                x += t
        return Interval._own(lo, hi)


def scale(a: Interval, k: float) -> Interval:
    """Return k * a for a float constant k, rounded outward."""
    with np.errstate(invalid="ignore", over="ignore"):
        if k >= 0:
            return Interval(down(a.lo * k), up(a.hi * k))
        return Interval(down(a.hi * k), up(a.lo * k))


def twice(a: Interval) -> Interval:
    """Return 2a (exact); where 2 lo overflows, 2 lo > the largest float, which is the bound (and so for hi)."""
    with np.errstate(over="ignore"):
        return Interval(np.minimum(2.0 * a.lo, _MAX), np.maximum(2.0 * a.hi, -_MAX))


def sq(a: Interval) -> Interval:
    """Return a^2 with the minimum 0 when a contains 0."""
    with np.errstate(over="ignore", invalid="ignore"):
        l2, h2 = a.lo * a.lo, a.hi * a.hi
        lo = np.where(a.lo >= 0, l2, np.where(a.hi <= 0, h2, 0.0))
        hi = np.maximum(l2, h2)
        return Interval(np.maximum(down(lo), 0.0), up(hi))


def fabs(a: Interval) -> Interval:
    """Return |a| (exact)."""
    lo = np.where(a.lo >= 0, a.lo, np.where(a.hi <= 0, -a.hi, 0.0))
    hi = np.maximum(np.abs(a.lo), np.abs(a.hi))
    return Interval(lo, hi)


def inv(a: Interval) -> Interval:
    """Return 1/a; unbounded when a contains 0."""
    zero = (a.lo <= 0) & (a.hi >= 0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        lo, hi = down(1.0 / a.hi), up(1.0 / a.lo)
    return _unbounded_where(zero, lo, hi)


def div(a: Interval, b: Interval) -> Interval:
    """Return a / b, rounded outward; unbounded when b contains 0."""
    zero = (b.lo <= 0) & (b.hi >= 0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        q1, q2, q3, q4 = a.lo / b.lo, a.lo / b.hi, a.hi / b.lo, a.hi / b.hi
        lo = np.minimum(np.minimum(q1, q2), np.minimum(q3, q4))
        hi = np.maximum(np.maximum(q1, q2), np.maximum(q3, q4))
    return _unbounded_where(zero, down(lo), up(hi))


def fmin(a: Interval, b: Interval) -> Interval:
    """Return min(a, b) (exact)."""
    return Interval(np.minimum(a.lo, b.lo), np.minimum(a.hi, b.hi))


def fmax(a: Interval, b: Interval) -> Interval:
    """Return max(a, b) (exact)."""
    return Interval(np.maximum(a.lo, b.lo), np.maximum(a.hi, b.hi))


def sqrt(a: Interval) -> Interval:
    """Return sqrt(a); unbounded where a reaches below 0 (a domain error)."""
    bad = a.lo < 0
    with np.errstate(invalid="ignore"):
        lo = np.maximum(down(np.sqrt(np.maximum(a.lo, 0.0))), 0.0)
        hi = up(np.sqrt(a.hi))
    return _unbounded_where(bad, lo, hi)


def _monotone(fn, a: Interval, clip_lo: float = -_INF, clip_hi: float = _INF) -> Interval:
    """Return an increasing libm function applied to the ends, widened, clipped to its range."""
    with np.errstate(all="ignore"):
        lo = np.maximum(widen_down(fn(a.lo)), clip_lo)
        hi = np.minimum(widen_up(fn(a.hi)), clip_hi)
    return Interval(lo, hi)


def exp(a: Interval) -> Interval:
    """Return exp(a)."""
    return _monotone(np.exp, a, 0.0)


def expm1(a: Interval) -> Interval:
    """Return exp(a) - 1."""
    return _monotone(np.expm1, a, -1.0)


def tanh(a: Interval) -> Interval:
    """Return tanh(a)."""
    return _monotone(np.tanh, a, -1.0, 1.0)


def log(a: Interval) -> Interval:
    """Return log(a); unbounded where a reaches 0 or below (a domain error)."""
    bad = a.lo <= 0
    out = _monotone(np.log, Interval(np.maximum(a.lo, 0.0), a.hi))
    return _unbounded_where(bad, out.lo, out.hi)


def log1p(a: Interval) -> Interval:
    """Return log(1 + a); unbounded where a reaches -1 or below."""
    bad = a.lo <= -1
    out = _monotone(np.log1p, Interval(np.maximum(a.lo, -1.0), a.hi))
    return _unbounded_where(bad, out.lo, out.hi)


def _hits(lo: np.ndarray, hi: np.ndarray, phase: float, period: float) -> np.ndarray:
    """Return where [lo, hi] may contain phase + k*period for an integer k (conservative)."""
    with np.errstate(invalid="ignore", over="ignore"):
        a = (lo - phase) / period
        b = (hi - phase) / period
        # The tolerance covers the rounding of pi and of the divisions; a false "maybe" only widens.
        tol = 1e-9 + 1e-14 * np.maximum(np.abs(a), np.abs(b))
        hit = np.floor(b + tol) >= np.ceil(a - tol)
    return hit | ~np.isfinite(a) | ~np.isfinite(b) | (np.abs(a) > 1e6) | (np.abs(b) > 1e6)


def _trig(fn, a: Interval, max_phase: float, min_phase: float) -> Interval:
    with np.errstate(invalid="ignore", over="ignore"):
        fl, fh = fn(a.lo), fn(a.hi)
        wide = ~(a.hi - a.lo < 2 * np.pi)
    lo = widen_down(np.minimum(fl, fh), absolute=_ABS_TRIG)
    hi = widen_up(np.maximum(fl, fh), absolute=_ABS_TRIG)
    hi = np.where(_hits(a.lo, a.hi, max_phase, 2 * np.pi), 1.0, hi)
    lo = np.where(_hits(a.lo, a.hi, min_phase, 2 * np.pi), -1.0, lo)
    return Interval(np.where(wide, -1.0, np.maximum(lo, -1.0)), np.where(wide, 1.0, np.minimum(hi, 1.0)))


def sin(a: Interval) -> Interval:
    """Return sin(a) with its extrema at pi/2 + 2k pi (max) and -pi/2 + 2k pi (min)."""
    return _trig(np.sin, a, np.pi / 2, -np.pi / 2)


def cos(a: Interval) -> Interval:
    """Return cos(a) with its extrema at 2k pi (max) and pi + 2k pi (min)."""
    return _trig(np.cos, a, 0.0, np.pi)


def tan(a: Interval) -> Interval:
    """Return tan(a); unbounded when a may contain a pole pi/2 + k pi."""
    with np.errstate(invalid="ignore", over="ignore"):
        pole = _hits(a.lo, a.hi, np.pi / 2, np.pi) | ~(a.hi - a.lo < np.pi)
        lo = widen_down(np.tan(a.lo), absolute=_ABS_TRIG)
        hi = widen_up(np.tan(a.hi), absolute=_ABS_TRIG)
    return _unbounded_where(pole, lo, hi)


def _int_power(a: Interval, p: int) -> Interval:
    """Return a^p for an integer p (exact monotonicity cases, widened libm pow)."""
    if p == 0:
        return Interval(np.ones(a.shape))
    if p == 1:
        return a
    if p == 2:
        return sq(a)
    if p < 0:
        return inv(_int_power(a, -p))
    with np.errstate(all="ignore"):
        if p % 2 == 1:  # odd: increasing
            return Interval(widen_down(np.power(a.lo, p)), widen_up(np.power(a.hi, p)))
        m = fabs(a)  # even: increasing in |a|
        return Interval(np.maximum(widen_down(np.power(m.lo, p)), 0.0), widen_up(np.power(m.hi, p)))


def constpow(a: Interval, p: float) -> Interval:
    """Return a^p for a constant p; a non-integer p needs a >= 0 (a > 0 if p < 0), else unbounded."""
    if not np.isfinite(p):
        return Interval(np.full(a.shape, -_INF), np.full(a.shape, _INF))
    if float(p).is_integer() and abs(p) < 2**31:
        return _int_power(a, int(p))
    bad = a.lo < 0 if p > 0 else a.lo <= 0
    base = Interval(np.maximum(a.lo, 0.0), a.hi)
    with np.errstate(all="ignore"):
        if p > 0:
            lo, hi = np.maximum(widen_down(np.power(base.lo, p)), 0.0), widen_up(np.power(base.hi, p))
        else:
            lo, hi = np.maximum(widen_down(np.power(base.hi, p)), 0.0), widen_up(np.power(base.lo, p))
    return _unbounded_where(bad, lo, hi)


def power(a: Interval, b: Interval) -> Interval:
    """Return a^b = exp(b log a) for a > 0; unbounded where a may be <= 0."""
    out = exp(mul(b, log(a)))
    return _unbounded_where(a.lo <= 0, out.lo, out.hi)


_UNARY = {
    "neg": neg,
    "sq": sq,
    "twice": twice,
    "sqrt": sqrt,
    "sin": sin,
    "cos": cos,
    "tan": tan,
    "exp": exp,
    "log": log,
    "tanh": tanh,
    "fabs": fabs,
    "inv": inv,
    "log1p": log1p,
    "expm1": expm1,
    "assign": lambda a: a,
}


_DOMAIN_OPS = {"sqrt", "log", "log1p", "inv", "tan", "div", "pow", "constpow"}


class IntervalBackend:
    """Interval arithmetic for ``Program.run``: every CasADi op in graph.UNARY_OPS/BINARY_OPS.

    ``invalid`` marks the boxes where an op with a restricted domain (sqrt, log, 1/x, tan,
    pow, ...) returned an unbounded side: the expression may be undefined there, so
    ``program_bounds`` makes every output of those boxes unbounded (never a claim, even
    if a later bounded op such as sin would hide it).
    """

    def __init__(self):
        self.invalid: np.ndarray | None = None

    def _check(self, name: str, out: Interval) -> Interval:
        if name in _DOMAIN_OPS:
            bad = np.isneginf(out.lo) | np.isposinf(out.hi)
            if np.any(bad):
                self.invalid = bad if self.invalid is None else (self.invalid | bad)
        return out

    def const(self, value: float, batch: int) -> Interval:
        return Interval(np.float64(value))

    def unary(self, name: str, a: Interval) -> Interval:
        return self._check(name, _UNARY[name](a))

    def binary(self, name: str, a: Interval, b: Interval, b_const: float | None) -> Interval:
        return self._check(name, self._binary(name, a, b, b_const))

    def _binary(self, name: str, a: Interval, b: Interval, b_const: float | None) -> Interval:
        if name == "add":
            return add(a, b)
        if name == "sub":
            return sub(a, b)
        if name == "mul":
            return mul(a, b)
        if name == "div":
            return div(a, b)
        if name == "fmin":
            return fmin(a, b)
        if name == "fmax":
            return fmax(a, b)
        if name in ("constpow", "pow"):
            # The exponent is read from b itself (not b_const), so a stale constant can never
            # slip in: one value across the batch is a constant power, anything else exp(b log a).
            bl, bh = np.broadcast_arrays(b.lo, b.hi)
            if bl.size and np.all(bl == bh) and np.all(bl == bl.flat[0]):
                return constpow(a, float(bl.flat[0]))
            return power(a, b)
        raise KeyError(f"unknown binary operation '{name}'")


def program_bounds(program: Program, lo: np.ndarray, hi: np.ndarray) -> list[Interval]:
    """Return interval enclosures of every output of a one-input program over boxes (K, n).

    Each output comes back dense with shape (K, rows, cols).
    """
    lo = np.atleast_2d(np.asarray(lo, dtype=float))
    hi = np.atleast_2d(np.asarray(hi, dtype=float))
    batch = lo.shape[0]
    inputs = [[Interval(lo[:, j], hi[:, j]) for j in range(lo.shape[1])]]
    backend = IntervalBackend()
    outs = program.run(backend, inputs, batch)
    invalid = None if backend.invalid is None else np.broadcast_to(backend.invalid, (batch,))
    result = []
    for (rows, cols), values in zip(program.out_shapes, outs):
        if not values:
            result.append(Interval(np.zeros((batch, rows, cols))))
            continue
        ls = np.stack([np.broadcast_to(v.lo, (batch,)) for v in values], axis=1)
        hs = np.stack([np.broadcast_to(v.hi, (batch,)) for v in values], axis=1)
        if invalid is not None:
            ls = np.where(invalid[:, None], -_INF, ls)
            hs = np.where(invalid[:, None], _INF, hs)
        result.append(
            Interval(ls.reshape(batch, cols, rows).transpose(0, 2, 1), hs.reshape(batch, cols, rows).transpose(0, 2, 1))
        )
    return result


def isum(a: Interval, axis: int) -> Interval:
    """Return the sum along an axis with a rigorous bound of the summation error."""
    n = np.broadcast_to(a.lo, a.shape).shape[axis]
    g = (n + 1) * 2 * _U
    with np.errstate(invalid="ignore", over="ignore"):
        lo = np.sum(np.broadcast_to(a.lo, a.shape), axis=axis)
        hi = np.sum(np.broadcast_to(a.hi, a.shape), axis=axis)
        elo = g * np.sum(np.abs(np.broadcast_to(a.lo, a.shape)), axis=axis) + n * _TINY
        ehi = g * np.sum(np.abs(np.broadcast_to(a.hi, a.shape)), axis=axis) + n * _TINY
        return Interval._own(down(lo - up(elo)), up(hi + up(ehi)))


def sum_up(t: np.ndarray, axis: int = -1) -> np.ndarray:
    """An upper bound of the exact sum of non-negative floats along an axis (``isum``'s error bound; NaN stays)."""
    n = t.shape[axis]
    with np.errstate(invalid="ignore", over="ignore"):
        total = np.sum(t, axis=axis)
        return up(total + up((n + 1) * 2 * _U * total + n * _TINY))


def idot(a: Interval, b: Interval, axis: int = -1) -> Interval:
    """Return sum(a * b) along an axis."""
    return isum(mul(a, b), axis)


# ---------------------------------------------------------------- the network in matrix form


def linear(X: Interval, W: np.ndarray, b: np.ndarray | None = None) -> Interval:
    """Return X @ W.T (+ b) over the last axis: midpoint-radius with a rigorous rounding term."""
    d = W.shape[1]
    g = (d + 8) * 2 * _U
    absW = np.abs(W)
    shape = np.broadcast_shapes(X.lo.shape, X.hi.shape)
    out_shape = shape[:-1] + (W.shape[0],)
    with np.errstate(invalid="ignore", over="ignore"):
        # 2-D operands: numpy would loop over the leading axes of an N-D matmul in small GEMMs.
        xl = np.broadcast_to(X.lo, shape).reshape(-1, d)
        xh = np.broadcast_to(X.hi, shape).reshape(-1, d)
        c = 0.5 * (xl + xh)
        r = np.maximum(up(xh - c), up(c - xl))
        mid = (c @ W.T).reshape(out_shape)
        both = np.concatenate([np.abs(c), r]) @ absW.T
        mag, rprod = both[: len(c)].reshape(out_shape), both[len(c) :].reshape(out_shape)
        if b is not None:
            mid = mid + b
            mag = mag + np.abs(b)
        # |fl(W c + b) - (W c + b)| <= gamma_{d+1} (|W||c| + |b|); the radius product is
        # rounded too, and so are mid -+ rad (error <= u (|mid| + rad) <= u (mag + rad)(1 + g)):
        # g = (d + 8) 2u covers all of them with room, so no extra rounding step is needed.
        rad = (rprod + g * mag) * (1 + g) + (d + 2) * _TINY
        # mid and mag come from two products that may sum in different orders (a gemv for one row and a gemm):
        # near the float range mid can overflow to inf with mag finite, and [inf, inf] is dropped by Interval.
        return Interval._own(mid - rad, mid + rad)


