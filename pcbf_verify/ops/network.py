"""The barrier network's input features and layers, once, in every form.

The network reads x~: ``(x_i - c_i) / s_i`` for an ordinary state and ``sin x_i, cos x_i``
for a periodic one; then ``z <- sigma(W z + b)`` per hidden layer and a scalar output
layer, plain (``output="linear"``) or through softplus (``output="softplus"``: MLP > 0
everywhere, so MLP^2 has no zero set inside X; docs/training.md, "A positive output layer").
Torch (values and the forward-mode Jacobian), CasADi, interval and linear-bound forms
(pcbf_verify.ops.linear) are the only places that spell this out; ``NeuralBarrier``, the
export, the filters and the prover call them, and the fast evaluator (certify.evaluator)
is tested against them.
"""

from __future__ import annotations

import functools
import itertools

import casadi as ca
import numpy as np
import torch

from pcbf_verify.interval import Interval, cos, div, intersect, inv, isum, linear, mul, sin, sub
from pcbf_verify.interval import add as iadd
from pcbf_verify.ops.activations import get_activation

OUTPUTS = ("linear", "softplus")  # the output layer: plain, or softplus(W z + b)


def output_activation(output: str):
    """The output layer's activation (None for a plain one); ValueError for an unknown name."""
    if output not in OUTPUTS:
        raise ValueError(f"the network's output must be one of {OUTPUTS}, not {output!r}")
    return None if output == "linear" else get_activation(output)


def layer_plan(weights: list, activation: str, output: str) -> tuple[list, tuple]:
    """(hidden layers as (W, b, activation), the plain last layer (W, b)) for the matrix forms.

    A softplus output is one more hidden layer of width 1 followed by the identity 1 x + 0, which every form
    evaluates exactly (a product by 1 and a sum with 0 are exact in floating point, and so in intervals).
    """
    act = get_activation(activation)
    hidden = [(W, b, act) for W, b in weights[:-1]]
    out = output_activation(output)
    if out is None:
        return hidden, tuple(weights[-1])
    W, b = weights[-1]
    return hidden + [(W, b, out)], (np.ones((1, 1)), np.zeros(1))


def feature_count(periodic: tuple[bool, ...]) -> int:
    """Network inputs: two per periodic state, one per other state."""
    return sum(2 if p else 1 for p in periodic)


def feature_columns(periodic: tuple[bool, ...]) -> list[list[int]]:
    """Per state, the columns of the network input it feeds (the layout of every ``features_*`` form)."""
    columns, j = [], 0
    for p in periodic:
        width = 2 if p else 1
        columns.append(list(range(j, j + width)))
        j += width
    return columns


# ---------------------------------------------------------------- torch


def features_torch(x: torch.Tensor, center: torch.Tensor, scale: torch.Tensor, periodic) -> torch.Tensor:
    """Network inputs (N, d) at states x (N, n)."""
    cols = []
    for i, p in enumerate(periodic):
        if p:
            cols += [torch.sin(x[:, i]), torch.cos(x[:, i])]
        else:
            cols.append((x[:, i] - center[i]) / scale[i])
    return torch.stack(cols, dim=1)


def features_and_jacobian_torch(x: torch.Tensor, center, scale, periodic) -> tuple[torch.Tensor, torch.Tensor]:
    """Network inputs (N, d) and their Jacobian in x (N, d, n)."""
    n = x.shape[1]
    eye = torch.eye(n, dtype=x.dtype)
    cols, jac = [], []
    for i, p in enumerate(periodic):
        if p:
            s, c = torch.sin(x[:, i]), torch.cos(x[:, i])
            cols += [s, c]
            jac += [c[:, None] * eye[i], -s[:, None] * eye[i]]
        else:
            cols.append((x[:, i] - center[i]) / scale[i])
            jac.append((eye[i] / scale[i]).expand(len(x), n))
    return torch.stack(cols, dim=1), torch.stack(jac, dim=1)


def mlp_torch(z: torch.Tensor, layers, activation: str, output: str = "linear") -> torch.Tensor:
    """Scalar output (N,) of layers [nn.Linear or (W, b)] at inputs z (N, d)."""
    act, out = get_activation(activation), output_activation(output)
    for k, layer in enumerate(layers):
        z = layer(z) if callable(layer) else z @ layer[0].T + layer[1]
        if k < len(layers) - 1:
            z = act.torch(z)
    z = z.squeeze(-1)
    return z if out is None else out.torch(z)


def mlp_and_jacobian_torch(z: torch.Tensor, jac: torch.Tensor, layers, activation: str, output: str = "linear"):
    """Scalar output (N,) and its Jacobian (N, n) from inputs z (N, d) with dz/dx (N, d, n), forward mode."""
    act, out = get_activation(activation), output_activation(output)
    for layer in layers[:-1]:
        pre = layer(z)
        jac = torch.einsum("oi,nik->nok", layer.weight, jac)
        z = act.torch(pre)
        jac = act.torch_derivative(pre, z)[:, :, None] * jac
    last = layers[-1]
    y = last(z).squeeze(-1)
    jy = torch.einsum("oi,nik->nok", last.weight, jac)[:, 0, :]
    if out is None:
        return y, jy
    value = out.torch(y)
    return value, out.torch_derivative(y, value)[:, None] * jy


# ---------------------------------------------------------------- CasADi


def flatten_weights(weights: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """All weights in one float64 vector: per layer W (column-major, CasADi's order) then b."""
    parts = []
    for W, b in weights:
        parts += [np.asarray(W, dtype=float).ravel(order="F"), np.asarray(b, dtype=float).ravel()]
    return np.concatenate(parts) if parts else np.zeros(0)


def features_casadi(x, center: np.ndarray, scale: np.ndarray, periodic) -> ca.SX:
    """The network input column as a CasADi expression of the state column x."""
    cols = []
    for i, p in enumerate(periodic):
        if p:
            cols += [ca.sin(x[i]), ca.cos(x[i])]
        else:
            cols.append((x[i] - float(center[i])) / float(scale[i]))
    return ca.vertcat(*cols)


def mlp_casadi(z, weights: list[tuple], activation: str, output: str = "linear"):
    """The scalar output for weights [(W, b)] (float arrays or SX), the output activation after the last layer."""
    act, out = get_activation(activation), output_activation(output)
    for k, (W, b) in enumerate(weights):
        W = ca.DM(W) if isinstance(W, np.ndarray) else W
        b = ca.DM(np.asarray(b).reshape(-1, 1)) if isinstance(b, np.ndarray) else b
        z = ca.mtimes(W, z) + b
        if k < len(weights) - 1:
            z = act.casadi(z)
    return z if out is None else out.casadi(z)


# ---------------------------------------------------------------- intervals


def features_interval(lo: np.ndarray, hi: np.ndarray, center, scale, periodic, order: int) -> list[Interval]:
    """Enclosures of the network input z (K, d), dz/dx (K, n, d), d2z/dx2 (K, n, n, d) and d3z/dx3 (K, n, n, n, d)
    over boxes (as many as order + 1)."""
    K, n = lo.shape
    d = feature_count(periodic)
    zl, zh = [], []
    Jl, Jh = np.zeros((K, n, d)), np.zeros((K, n, d))
    Hl = np.zeros((K, n, n, d)) if order >= 2 else None
    Hh = np.zeros_like(Hl) if order >= 2 else None
    Tl = np.zeros((K, n, n, n, d)) if order >= 3 else None
    Th = np.zeros_like(Tl) if order >= 3 else None
    Ql = np.zeros((K, n, n, n, n, d)) if order >= 4 else None
    Qh = np.zeros_like(Ql) if order >= 4 else None
    j = 0
    for i, p in enumerate(periodic):
        X = Interval(lo[:, i], hi[:, i])
        if p:
            S, C = sin(X), cos(X)
            zl += [S.lo, C.lo]
            zh += [S.hi, C.hi]
            Jl[:, i, j], Jh[:, i, j] = C.lo, C.hi
            Jl[:, i, j + 1], Jh[:, i, j + 1] = -S.hi, -S.lo
            if order >= 2:
                Hl[:, i, i, j], Hh[:, i, i, j] = -S.hi, -S.lo
                Hl[:, i, i, j + 1], Hh[:, i, i, j + 1] = -C.hi, -C.lo
            if order >= 3:  # third derivatives: -cos for sin, sin for cos
                Tl[:, i, i, i, j], Th[:, i, i, i, j] = -C.hi, -C.lo
                Tl[:, i, i, i, j + 1], Th[:, i, i, i, j + 1] = S.lo, S.hi
            if order >= 4:  # fourth derivatives: sin and cos themselves
                Ql[:, i, i, i, i, j], Qh[:, i, i, i, i, j] = S.lo, S.hi
                Ql[:, i, i, i, i, j + 1], Qh[:, i, i, i, i, j + 1] = C.lo, C.hi
            j += 2
        else:
            Z = div(sub(X, Interval(float(center[i]))), Interval(float(scale[i])))
            zl.append(Z.lo)
            zh.append(Z.hi)
            D = inv(Interval(float(scale[i])))
            Jl[:, i, j], Jh[:, i, j] = D.lo, D.hi
            j += 1
    out = [Interval(np.stack(zl, axis=1), np.stack(zh, axis=1))]
    if order >= 1:
        out.append(Interval(Jl, Jh))
    if order >= 2:
        out.append(Interval(Hl, Hh))
    if order >= 3:
        out.append(Interval(Tl, Th))
    if order >= 4:
        out.append(Interval(Ql, Qh))
    return out


@functools.lru_cache(maxsize=None)
def _sorted_triples(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The index triples i <= j <= k of n states, and for every (i, j, k) of n^3 the position of its sorted triple."""
    triples = [(i, j, k) for i in range(n) for j in range(i, n) for k in range(j, n)]
    position = {t: p for p, t in enumerate(triples)}
    full = np.array([position[tuple(sorted(t))] for t in itertools.product(range(n), repeat=3)])
    i, j, k = (np.array(a) for a in zip(*triples))
    return i, j, k, full


@functools.lru_cache(maxsize=None)
def _sorted_pairs(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The index pairs i <= j of n states, and for every (i, j) of n^2 the position of its sorted pair."""
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    position = {t: p for p, t in enumerate(pairs)}
    full = np.array([position[tuple(sorted(t))] for t in itertools.product(range(n), repeat=2)])
    i, j = (np.array(a) for a in zip(*pairs))
    return i, j, full


@functools.lru_cache(maxsize=None)
def _compact_tables(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For the sorted triples (i, j, k): the pair positions of (i, j), (i, k), (j, k); for the sorted pairs (a, b)
    and every k: the triple position of (a, b, k) sorted, as (n, pairs) (k first, the layout ``_centred`` sums)."""
    pi, pj, pair_full = _sorted_pairs(n)
    i, j, k, triple_full = _sorted_triples(n)
    pair_of = pair_full.reshape(n, n)
    triple_of = triple_full.reshape(n, n, n)
    return pair_of[i, j], pair_of[i, k], pair_of[j, k], triple_of[pi, pj, :].T


def _pairs_of(H: Interval) -> Interval:
    """H (K, n, n, d) at its sorted pairs (K, pairs, d)."""
    pi, pj, _ = _sorted_pairs(H.lo.shape[1])
    return Interval(H.lo[:, pi, pj], H.hi[:, pi, pj])


def _triples_of(T: Interval) -> Interval:
    """T (K, n, n, n, d) at its sorted triples (K, triples, d)."""
    i, j, k, _ = _sorted_triples(T.lo.shape[1])
    return Interval(T.lo[:, i, j, k], T.hi[:, i, j, k])


def _gather(X: Interval, index: np.ndarray, shape: tuple) -> Interval:
    """X (K, m, d) gathered along axis 1 by ``index`` and reshaped to (K, *shape, d): a compact tensor copied out."""
    K, d = X.lo.shape[0], X.lo.shape[-1]
    return Interval(X.lo[:, index].reshape(K, *shape, d), X.hi[:, index].reshape(K, *shape, d))


def _compact(derivs: list[Interval]) -> list[Interval]:
    """[value, J, H, T] with H (K, n, n, d) kept at its sorted pairs and T (K, n, n, n, d) at its sorted triples.

    The true H and T are symmetric in their state indices, and every operation of ``mlp_interval`` keeps the
    enclosures symmetric entry for entry (the same floats at (i, j) and (j, i): interval products are commutative
    and the sums run over the same terms), so each is computed once, at its sorted index (3-D: 6 of 9 and 10 of 27
    entries; 6-D: 21 of 36 and 56 of 216), bit for bit what the full tensors hold there.
    """
    return [derivs[0], derivs[1], _pairs_of(derivs[2]), _triples_of(derivs[3])]


def _expand(derivs: list[Interval], n: int) -> list[Interval]:
    """The full H (K, n, n, d) and T (K, n, n, n, d) from ``_compact``'s, each entry copied to its permutations."""
    return [derivs[0], derivs[1], _gather(derivs[2], _sorted_pairs(n)[2], (n, n)),
            _gather(derivs[3], _sorted_triples(n)[3], (n, n, n))]


def _third_compact(acts: list[Interval], JY: Interval, HY: Interval, TY: Interval) -> Interval:
    """``_third`` on compact H and T (``_compact``): the third derivatives (K, triples, d), not copied out."""
    n = JY.lo.shape[1]
    i, j, k, _ = _sorted_triples(n)
    ij, ik, jk, _ = _compact_tables(n)
    S1, S2, S3 = (a[:, None, :] for a in acts[1:4])
    Ji, Jj, Jk = JY[:, i, :], JY[:, j, :], JY[:, k, :]
    cube = mul(mul(Ji, Jj), Jk)
    mixed = iadd(iadd(mul(HY[:, ij, :], Jk), mul(HY[:, ik, :], Jj)), mul(HY[:, jk, :], Ji))
    return iadd(iadd(mul(S3, cube), mul(S2, mixed)), mul(S1, TY))


def _third(acts: list[Interval], JY: Interval, HY: Interval, TY: Interval) -> Interval:
    """The third derivatives (K, n, n, n, d) of sigma(Y) from sigma's first three derivatives and Y's (chain rule).

    The true third derivatives are symmetric in (i, j, k), so each is enclosed once, at its sorted triple (n(n+1)(n+2)/6
    of the n^3: 10 of 27 in 3-D, 56 of 216 in 6-D), and copied to its permutations: an enclosure of the value at
    (i, j, k) is one of the value at every permutation.
    """
    n = JY.lo.shape[1]
    third = _third_compact(acts, JY, _pairs_of(HY), _triples_of(TY))
    return _gather(third, _sorted_triples(n)[3], (n, n, n))


def _put(X: Interval, positions: tuple, total: int) -> Interval:
    """A derivative tensor (K, n, ..., d) reshaped to broadcast with its axes at ``positions`` of ``total``."""
    K, d = X.lo.shape[0], X.lo.shape[-1]
    shape = [K] + [1] * total + [d]
    for p in positions:
        shape[1 + p] = X.lo.shape[1]
    return Interval(X.lo.reshape(shape), X.hi.reshape(shape))


def _fourth(acts: list[Interval], JY: Interval, HY: Interval, TY: Interval, QY: Interval) -> Interval:
    """The fourth derivatives (K, n, n, n, n, d) of sigma(Y) (Faa di Bruno: the partitions of four indices)."""
    S1, S2, S3, S4 = (a[:, None, None, None, None, :] for a in acts[1:5])
    J = [_put(JY, (p,), 4) for p in range(4)]
    H = {(p, q): _put(HY, (p, q), 4) for p in range(4) for q in range(p + 1, 4)}
    T = {t: _put(TY, t, 4) for t in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3))}
    quad = mul(mul(J[0], J[1]), mul(J[2], J[3]))
    hjj = None
    for (p, q), Hpq in H.items():
        r, s = (i for i in range(4) if i not in (p, q))
        term = mul(Hpq, mul(J[r], J[s]))
        hjj = term if hjj is None else iadd(hjj, term)
    tj = None
    for t, Tt in T.items():
        (r,) = (i for i in range(4) if i not in t)
        term = mul(Tt, J[r])
        tj = term if tj is None else iadd(tj, term)
    hh = iadd(iadd(mul(H[(0, 1)], H[(2, 3)]), mul(H[(0, 2)], H[(1, 3)])), mul(H[(0, 3)], H[(1, 2)]))
    return iadd(iadd(mul(S4, quad), mul(S3, hjj)), iadd(mul(S2, iadd(tj, hh)), mul(S1, QY)))


def _layer(W, b, derivs: list[Interval], order: int) -> list[Interval]:
    """A layer's pre-activation Y = W z + b and its derivatives in x, from enclosures [z, dz/dx, ...]."""
    return [linear(derivs[0], W, b)] + [linear(D, W) for D in derivs[1:order + 1]]  # Y, JY (K,n,d), HY, TY, QY


def _activate(act, pre: list[Interval], order: int, compact: bool = False) -> list[Interval]:
    """sigma(Y) and its derivatives in x from the pre-activation's (chain rule up to order 4; ``compact``: order 3
    with H and T at their sorted indices, see ``_compact``)."""
    acts = act.interval(pre[0], order)
    out = [acts[0]]
    if compact:
        JY, HY, TY, S1 = pre[1], pre[2], pre[3], acts[1]
        pi, pj, _ = _sorted_pairs(JY.lo.shape[1])
        outer = mul(JY[:, pi, :], JY[:, pj, :])
        return [acts[0], mul(S1[:, None, :], JY), iadd(mul(acts[2][:, None, :], outer), mul(S1[:, None, :], HY)),
                _third_compact(acts, JY, HY, TY)]
    if order >= 1:
        JY, S1 = pre[1], acts[1]
        out.append(mul(S1[:, None, :], JY))
        if order >= 2:
            HY = pre[2]
            outer = mul(JY[:, :, None, :], JY[:, None, :, :])
            out.append(iadd(mul(acts[2][:, None, None, :], outer), mul(S1[:, None, None, :], HY)))
            if order >= 3:
                out.append(_third(acts, JY, HY, pre[3]))
                if order >= 4:
                    out.append(_fourth(acts, JY, HY, pre[3], pre[4]))
    return out


def _step(nxt: Interval, axis: int, dx: Interval) -> Interval:
    """The mean-value term D^(j+1)(box) . dx: ``nxt`` contracted with dx over its derivative axis ``axis``."""
    d = dx.lo.reshape(dx.lo.shape + (1,) * (nxt.lo.ndim - 2))
    u = dx.hi.reshape(d.shape)
    return isum(mul(Interval(np.moveaxis(nxt.lo, axis, 1), np.moveaxis(nxt.hi, axis, 1)), Interval(d, u)), 1)


def _centred(box: list[Interval], centre: list[Interval], dx: Interval, order: int,
             compact: bool = False) -> list[Interval]:
    """Intersect each enclosure over the box with the mean-value form of the next derivative:
    D^j(x) in D^j(x0) + D^(j+1)(box) . dx (the last order keeps its natural enclosure; ``compact``: see ``_compact``)."""
    out = list(box)
    if compact:
        n = box[1].lo.shape[1]
        *_, pair_k = _compact_tables(n)
        # the value from J and J from the full H as below; each sorted pair (a, b) of H from T[a, b, k] . dx_k,
        # with k on axis 1 as the full form sums it
        steps = [_step(box[1], 1, dx), _step(_gather(box[2], _sorted_pairs(n)[2], (n, n)), 2, dx),
                 _step(_gather(box[3], pair_k, pair_k.shape), 1, dx)]
    else:
        steps = [_step(box[j + 1], 1 + j, dx) for j in range(order)]  # (K, n, [n, ...], d): contract axis 1 + j
    for j in range(order):
        out[j] = intersect(box[j], iadd(centre[j], steps[j]))
    return out


def mlp_interval(feats: list[Interval], weights, activation: str, order: int,
                 centre: list[Interval] | None = None, dx: Interval | None = None,
                 compact: bool | None = None, output: str = "linear") -> list[Interval]:
    """Enclosures of the output (K,), and by order its gradient (K, n), Hessian (K, n, n) and third derivatives
    (K, n, n, n), layer by layer.

    ``feats`` is what ``features_interval`` returns for the same order.  With ``centre`` (the same at the box
    centres) and ``dx`` (the box minus its centre, (K, n)), every layer's enclosures are intersected with
    their mean-value forms (``_centred``), which keeps them tight on small boxes.
    """
    hidden, (W, b) = layer_plan(weights, activation, output)
    box = list(feats[:order + 1])
    mid = list(centre[:order + 1]) if centre is not None else None
    # The second-order form's case, order 3: H and T at their sorted indices (see _compact); the same floats as
    # the full tensors (``compact=False``), which a test compares entry for entry.
    compact = order == 3 if compact is None else bool(compact and order == 3)
    if compact:
        n = box[1].lo.shape[1]
        box = _compact(box)
        mid = _compact(mid) if mid is not None else None
    for Wk, bk, act in hidden:
        pre = _layer(Wk, bk, box, order)
        if mid is not None:
            pre_mid = _layer(Wk, bk, mid, order)
            pre = _centred(pre, pre_mid, dx, order, compact)
            mid = _activate(act, pre_mid, order, compact)
        box = _activate(act, pre, order, compact)
        if mid is not None:
            box = _centred(box, mid, dx, order, compact)
    out = _layer(W, b, box, order)
    if mid is not None:
        out = _centred(out, _layer(W, b, mid, order), dx, order, compact)
    if compact:
        out = _expand(out, n)
    return [Interval(o.lo[..., 0], o.hi[..., 0]) for o in out]  # the single output's axis

