"""Interval bounds of a barrier and its condition over boxes: the prover's enclosures.

Each barrier gives its natural-form enclosures (``Barrier.raw_bounds``: the network in
matrix form with each activation's interval form from ``pcbf_verify.ops``, the system's
graphs walked with ``IntervalBackend``).  Here they are tightened for the prover: a
mean-value (first-order Taylor) form intersected with the natural form, and a Lagrangian
bound of c on the part of a box where h_theta >= level.

What is enclosed is the real-valued function the float64 weights define, with each
activation exactly as the model format defines it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pcbf_verify.interval import (
    Interval,
    add,
    idot,
    intersect,
    linear,
    mul,
    sub,
)


def network_bounds(barrier, lo: np.ndarray, hi: np.ndarray, order: int = 1) -> list[Interval]:
    """Return enclosures of a neural barrier's MLP(features(x)) (K,), and by order its gradient and Hessian."""
    return barrier.network_bounds(lo, hi, order)


def raw_bounds(barrier, lo: np.ndarray, hi: np.ndarray, order: int = 1) -> dict[str, Interval]:
    """Return natural-form enclosures over boxes: h_theta; by order grad, c_v (K,k); grad_c_v (K,k,n)."""
    return barrier.raw_bounds(lo, hi, order)


def has_second_order(barrier) -> bool:
    """Return whether the mean-value form is available (the system and barrier are smooth)."""
    return barrier.has_second_order()


@dataclass
class BarrierBounds:
    """Enclosures over K boxes of h_theta (K,), grad h_theta (K,n), c_v (K,k) and lb of c = max_v c_v.

    ``mid_h_theta`` and ``mid_c_v`` enclose the values at the box centres ``mid``.
    ``c_lower_in_set`` (when a level was given) is a lower bound of c valid only on the
    part of each box where h_theta >= level; it is at least ``c_lower``.
    """

    h_theta: Interval
    grad: Interval | None
    c_v: Interval | None
    c_lower: np.ndarray | None
    mid: np.ndarray
    mid_h_theta: Interval
    mid_c_v: Interval | None
    c_lower_in_set: np.ndarray | None = None


LAGRANGE_FACTORS = (0.5, 1.0, 2.0)


def _lower_in_set(at_mid: dict, box: dict, dx: Interval, level: float) -> np.ndarray:
    """Return a lower bound of c on {x in B : h_theta(x) >= level}, by a Lagrangian relaxation.

    For any lam >= 0, phi_v = c_v - lam (h_theta - level) >= L on all of B implies
    c >= c_v >= L + lam (h_theta - level) >= L where h_theta >= level.  phi_v is bounded
    by its mean-value form; lam is a heuristic (any value >= 0 is sound): the one that
    makes the centre gradient of phi_v orthogonal to grad h_theta, and a few multiples.
    """
    G, Gh = box["grad_c_v"], box["grad"]  # (K, k, n), (K, n)
    with np.errstate(invalid="ignore", over="ignore"):  # an unbounded side gives NaN here: lam = 0 below, still sound
        gc = 0.5 * (G.lo + G.hi)
        gh = 0.5 * (Gh.lo + Gh.hi)
    with np.errstate(all="ignore"):
        lam0 = np.einsum("kvn,kn->kv", gc, gh) / np.maximum(np.einsum("kn,kn->k", gh, gh), 1e-300)[:, None]
    lam0 = np.where(np.isfinite(lam0), np.maximum(lam0, 0.0), 0.0)
    h_shift = sub(at_mid["h_theta"], Interval(np.float64(level)))[:, None]  # (K, 1)
    best = np.full(lam0.shape[0], -np.inf)
    for factor in LAGRANGE_FACTORS:
        lam = Interval(factor * lam0)  # exact floats >= 0, used as given
        phi_mid = sub(at_mid["c_v"], mul(lam, h_shift))
        grad_phi = sub(G, mul(lam[:, :, None], Gh[:, None, :]))
        phi = _mean_value(phi_mid, grad_phi, dx[:, None, :])
        best = np.maximum(best, np.max(phi.lo, axis=1))
    return best


def between_weights(k: int) -> np.ndarray:
    """Convex weights (J, k) over the k vertices whose rows sum to 1 exactly in floats: the midpoint of every
    pair (up to 8 vertices), and the centroid where k is a power of two (1/k exact, its partial sums too)."""
    rows = []
    if 2 <= k <= 8:
        for i in range(k):
            for j in range(i + 1, k):
                w = np.zeros(k)
                w[i] = w[j] = 0.5
                rows.append(w)
    if k > 2 and k & (k - 1) == 0:
        rows.append(np.full(k, 1.0 / k))
    return np.array(rows).reshape(-1, k)


def with_inputs_between(box: dict, at_mid: dict) -> tuple[dict, dict]:
    """``box`` and ``at_mid`` with c_v and grad_c_v extended by inputs between the vertices (``between_weights``).

    c_u is affine in u, so for u = sum_v w_v v with w >= 0 and sum w = 1 exactly, c_u = sum_v w_v c_v <= max_v c_v:
    a lower bound of c_u on a box is one of c.  No single vertex may work on a whole box where the best vertex
    changes inside it (the planar quadrotor's two thrusts, whose difference turns it at 65 rad/s^2 per newton:
    each vertex's c changes fast across the box, a constant thrust in between much less); a constant input in
    between can.  The combinations go through ``linear``, which bounds the rounding of the weighted sums, and
    each enclosure of c_u keeps its own mean-value form: sum_v w_v grad c_v(xi_v) lies in sum_v w_v grad_c_v(B).
    """
    k = at_mid["c_v"].shape[-1]
    W = between_weights(k)
    if len(W) == 0:
        return box, at_mid

    def extend(values: Interval, axis: int) -> Interval:
        moved = Interval(np.moveaxis(values.lo, axis, -1), np.moveaxis(values.hi, axis, -1))
        mixed = linear(moved, W)
        return Interval(np.moveaxis(np.concatenate([moved.lo, mixed.lo], axis=-1), -1, axis),
                        np.moveaxis(np.concatenate([moved.hi, mixed.hi], axis=-1), -1, axis))

    return ({**box, "c_v": extend(box["c_v"], 1), "grad_c_v": extend(box["grad_c_v"], 1)},
            {**at_mid, "c_v": extend(at_mid["c_v"], 1)})


def _mean_value(center: Interval, deriv: Interval, dx: Interval) -> Interval:
    """Return center + deriv . dx (sum over the last axis)."""
    return add(center, idot(deriv, dx, axis=-1))


def barrier_bounds(
    barrier,
    lo: np.ndarray,
    hi: np.ndarray,
    mean_value: bool = True,
    condition: bool = True,
    level: float | None = None,
) -> BarrierBounds:
    """Return rigorous enclosures of h_theta, its gradient, each c_v and lb(c) over boxes (K, n).

    Works for NeuralBarrier (matrix form) and AnalyticBarrier (graph walk).  With
    ``mean_value`` the natural form is intersected with the first-order Taylor form
    around the box centres; ``condition=False`` bounds h_theta only (cheaper); a
    ``level`` adds ``c_lower_in_set``, a bound of c on {h_theta >= level} within each box.
    """
    lo = np.atleast_2d(np.asarray(lo, dtype=float))
    hi = np.atleast_2d(np.asarray(hi, dtype=float))
    if lo.shape != hi.shape or lo.shape[1] != barrier.system.n:
        raise ValueError(f"boxes must be (K, {barrier.system.n}) arrays of equal shape")
    mid = 0.5 * (lo + hi)
    mid = np.minimum(np.maximum(mid, lo), hi)
    mean_value = mean_value and (not condition or has_second_order(barrier))
    order_box = (2 if mean_value else 1) if condition else (1 if mean_value else 0)
    order_mid = 1 if condition else 0
    box = raw_bounds(barrier, lo, hi, order_box)
    at_mid = raw_bounds(barrier, mid, mid, order_mid)
    h_theta = box["h_theta"]
    c_v = box.get("c_v")
    if mean_value:
        dx = sub(Interval(lo), Interval(mid))
        dx = Interval(dx.lo, sub(Interval(hi), Interval(mid)).hi)
        h_theta = intersect(h_theta, _mean_value(at_mid["h_theta"], box["grad"], dx))
        if condition:
            c_v = intersect(c_v, _mean_value(at_mid["c_v"], box["grad_c_v"], dx[:, None, :]))
    c_lower = None if c_v is None else np.max(c_v.lo, axis=1)
    mixed_box, mixed_mid = box, at_mid
    if mean_value and condition:
        # The same forms for inputs between the vertices (constant on the box): lb max_v c_v >= lb c_u.
        mixed_box, mixed_mid = with_inputs_between(box, at_mid)
        k = at_mid["c_v"].shape[-1]  # the vertices' own mean-value forms are in c_v already
        if mixed_mid["c_v"].shape[-1] > k:
            mixed = _mean_value(mixed_mid["c_v"][:, k:], mixed_box["grad_c_v"][:, k:], dx[:, None, :])
            c_lower = np.maximum(c_lower, np.max(mixed.lo, axis=1))
    c_in_set = None
    if condition and level is not None:
        c_in_set = c_lower
        if mean_value:
            c_in_set = np.maximum(c_lower, _lower_in_set(mixed_mid, mixed_box, dx, float(level)))
    return BarrierBounds(
        h_theta=h_theta,
        grad=box.get("grad"),
        c_v=c_v,
        c_lower=c_lower,
        mid=mid,
        mid_h_theta=at_mid["h_theta"],
        mid_c_v=at_mid.get("c_v"),
        c_lower_in_set=c_in_set,
    )

