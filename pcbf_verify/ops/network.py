"""The barrier network's input features and layers, once, in every form.

The network reads x~: ``(x_i - c_i) / s_i`` for an ordinary state and ``sin x_i, cos x_i``
for a periodic one; then ``z <- sigma(W z + b)`` per hidden layer and a scalar output
layer.  Torch (values and the forward-mode Jacobian), CasADi and interval forms below
are the only places that spell this out; ``NeuralBarrier``, the export, the filters,
the fast evaluator and the prover all call them.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import torch

from pcbf_verify.interval import Interval, cos, div, inv, linear, mul, sin, sub
from pcbf_verify.interval import add as iadd
from pcbf_verify.ops.activations import get_activation


def feature_count(periodic: tuple[bool, ...]) -> int:
    """Network inputs: two per periodic state, one per other state."""
    return sum(2 if p else 1 for p in periodic)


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


def mlp_torch(z: torch.Tensor, layers, activation: str) -> torch.Tensor:
    """Scalar output (N,) of layers [nn.Linear or (W, b)] at inputs z (N, d)."""
    act = get_activation(activation)
    for k, layer in enumerate(layers):
        z = layer(z) if callable(layer) else z @ layer[0].T + layer[1]
        if k < len(layers) - 1:
            z = act.torch(z)
    return z.squeeze(-1)


def mlp_and_jacobian_torch(z: torch.Tensor, jac: torch.Tensor, layers, activation: str):
    """Scalar output (N,) and its Jacobian (N, n) from inputs z (N, d) with dz/dx (N, d, n), forward mode."""
    act = get_activation(activation)
    for layer in layers[:-1]:
        pre = layer(z)
        jac = torch.einsum("oi,nik->nok", layer.weight, jac)
        z = act.torch(pre)
        jac = act.torch_derivative(pre, z)[:, :, None] * jac
    last = layers[-1]
    y = last(z).squeeze(-1)
    return y, torch.einsum("oi,nik->nok", last.weight, jac)[:, 0, :]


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


def mlp_casadi(z, weights: list[tuple], activation: str):
    """The scalar output for weights [(W, b)] (float arrays or SX), no activation after the last layer."""
    act = get_activation(activation)
    for k, (W, b) in enumerate(weights):
        W = ca.DM(W) if isinstance(W, np.ndarray) else W
        b = ca.DM(np.asarray(b).reshape(-1, 1)) if isinstance(b, np.ndarray) else b
        z = ca.mtimes(W, z) + b
        if k < len(weights) - 1:
            z = act.casadi(z)
    return z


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
    return out


def _third(acts: list[Interval], JY: Interval, HY: Interval, TY: Interval) -> Interval:
    """The third derivatives (K, n, n, n, d) of sigma(Y) from sigma's first three derivatives and Y's (chain rule)."""
    S1, S2, S3 = (a[:, None, None, None, :] for a in acts[1:4])
    Ji, Jj, Jk = JY[:, :, None, None, :], JY[:, None, :, None, :], JY[:, None, None, :, :]
    cube = mul(mul(Ji, Jj), Jk)
    mixed = iadd(iadd(mul(HY[:, :, :, None, :], Jk), mul(HY[:, :, None, :, :], Jj)), mul(HY[:, None, :, :, :], Ji))
    return iadd(iadd(mul(S3, cube), mul(S2, mixed)), mul(S1, TY))


def mlp_interval(feats: list[Interval], weights, activation: str, order: int) -> list[Interval]:
    """Enclosures of the output (K,), and by order its gradient (K, n), Hessian (K, n, n) and third derivatives
    (K, n, n, n), layer by layer.

    ``feats`` is what ``features_interval`` returns for the same order.
    """
    act = get_activation(activation)
    z = feats[0]
    J = feats[1] if order >= 1 else None
    H = feats[2] if order >= 2 else None
    T = feats[3] if order >= 3 else None
    for W, b in weights[:-1]:
        Y = linear(z, W, b)
        acts = act.interval(Y, order)
        z = acts[0]
        if order >= 1:
            JY = linear(J, W)  # (K, n, d)
            S1 = acts[1]
            if order >= 2:
                HY = linear(H, W)  # (K, n, n, d)
                if order >= 3:
                    T = _third(acts, JY, HY, linear(T, W))
                outer = mul(JY[:, :, None, :], JY[:, None, :, :])
                H = iadd(mul(acts[2][:, None, None, :], outer), mul(S1[:, None, None, :], HY))
            J = mul(S1[:, None, :], JY)
    W, b = weights[-1]
    out = [linear(z, W, b)[:, 0]]
    if order >= 1:
        out.append(linear(J, W)[:, :, 0])
    if order >= 2:
        out.append(linear(H, W)[:, :, :, 0])
    if order >= 3:
        out.append(linear(T, W)[:, :, :, :, 0])
    return out
