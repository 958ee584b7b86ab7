"""Linear forms of a CasADi graph (pcbf_verify/ops/graph_forms.py) contain the graph's values at sampled points.

The truth is CasADi's own float64 evaluation of the same expressions (and of their symbolic Hessians),
independent of the form code; every op the interval code knows appears in one expression, on boxes from
1e-4 to the whole of X.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from pcbf_verify.bounds import SystemBounds
from pcbf_verify.graph import Program
from pcbf_verify.ops.graph_forms import graph_forms, system_forms
from pcbf_verify.ops.linear import box_frame
from pcbf_verify.systems import CATALOG

POINTS = 48


def _tol(v):
    return 1e-9 * (1.0 + np.abs(v))


def _boxes(lo, hi, rng, count, log_width):
    width = (hi - lo) * 10.0**log_width * rng.uniform(0.5, 1.0, (count, len(lo)))
    centre = lo + (hi - lo) * rng.random((count, len(lo)))
    return np.maximum(centre - width / 2, lo), np.minimum(centre + width / 2, hi)


def _samples(lo, hi, rng):
    K, n = lo.shape
    x = lo[:, None, :] + (hi - lo)[:, None, :] * rng.random((K, POINTS, n))
    x[:, 0], x[:, 1] = lo, hi
    return x


def _check(fn: ca.Function, lo, hi, rng):
    """Every output element: lower line <= value <= upper line at each sample, and within the range."""
    K, n = lo.shape
    pairs = graph_forms(Program(fn), lo, hi)
    mid, _ = box_frame(lo, hi)
    x = _samples(lo, hi, rng)
    flat = x.reshape(-1, n)
    outs = fn.map(len(flat))(ca.DM(flat.T))
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    dx = x - mid[:, None, :]
    for o, out in enumerate(pairs):
        rows, cols = fn.size1_out(o), fn.size2_out(o)
        values = np.asarray(outs[o])  # (rows, cols * points)
        for e, (form, rng_iv) in enumerate(out):
            r, c = e % rows, e // rows
            true = values[r, c::cols].reshape(K, POINTS)
            low = form.rl[:, None] + np.einsum("kn,kpn->kp", form.gl, dx)
            upp = form.ru[:, None] + np.einsum("kn,kpn->kp", form.gu, dx)
            finite = np.isfinite(true)
            assert np.all(~finite | (low <= true + _tol(true))), f"output {o} element {e}: below the lower line"
            assert np.all(~finite | (true <= upp + _tol(true))), f"output {o} element {e}: above the upper line"
            inside = (rng_iv.lo[:, None] <= true + _tol(true)) & (true <= rng_iv.hi[:, None] + _tol(true))
            assert np.all(~finite | inside), f"output {o} element {e}: outside its range"


def every_op_function() -> ca.Function:
    x = ca.SX.sym("x", 2)
    a, b = x[0], x[1]
    exprs = [ca.sqrt(a + 2.0), ca.log(b + 3.0), ca.tan(0.3 * a), 1.0 / (b + 4.0), a / (b + 3.0), (a + 2.5) ** 1.5,
             ca.fabs(a - b), ca.fmin(a, b) + ca.fmax(a, 2 * b), ca.power(a + 3.0, b + 2.0) * 0.01, ca.exp(a * b),
             ca.sin(3 * a) * ca.cos(b), ca.tanh(2 * a - b), ca.log1p(b + 0.9), ca.expm1(a), a * a + 2 * b, -a * b]
    return ca.Function("every_op", [x], [ca.vertcat(*exprs)])


@pytest.mark.parametrize("log_width", [-4.0, -2.0, -1.0, 0.0])
def test_every_op_is_enclosed(log_width):
    rng = np.random.default_rng(int(10 * -log_width) + 1)
    lo, hi = _boxes(np.array([-1.0, -1.0]), np.array([1.0, 1.0]), rng, 12, log_width)
    _check(every_op_function(), lo, hi, rng)


@pytest.mark.parametrize("name", sorted(CATALOG))
@pytest.mark.parametrize("log_width", [-3.0, -1.5, 0.0])
def test_catalog_systems_h_grad_h_fields_and_second_derivatives_are_enclosed(name, log_width):
    system = CATALOG[name]()
    rng = np.random.default_rng(7)
    count = 4 if system.n > 6 else 8
    lo, hi = _boxes(system.lo, system.hi, rng, count, log_width)
    sysb = SystemBounds(system)
    k = system.inputs.vertices.shape[0]
    program = sysb.programs[2] if sysb.smooth else sysb.programs[1]
    forms = system_forms(program, lo, hi, k)
    x = _samples(lo, hi, rng)[:, :12]
    K, P, n = x.shape
    mid, _ = box_frame(lo, hi)
    dx = x - mid[:, None, :]
    ev = system.evaluate(x.reshape(-1, n))
    F = ev["f"][:, None, :] + np.einsum("nij,kj->nki", ev["g"], system.inputs.vertices)
    truth = {"h": ev["h"].reshape(K, P), "grad_h": ev["grad_h"].reshape(K, P, n), "F": F.reshape(K, P, k, n)}
    for key, true in truth.items():
        form, rng_iv = forms[key]
        low = form.rl[:, None] + np.einsum("kn...,kpn->kp...", form.gl, dx)
        upp = form.ru[:, None] + np.einsum("kn...,kpn->kp...", form.gu, dx)
        assert np.all(low <= true + _tol(true)), f"{name} {key}: below the lower line"
        assert np.all(true <= upp + _tol(true)), f"{name} {key}: above the upper line"
        assert np.all(rng_iv.lo[:, None] <= true + _tol(true)) and np.all(true <= rng_iv.hi[:, None] + _tol(true))
    if "hess_h" in forms:
        hess = ca.Function("H", [system.x], [ca.densify(ca.jacobian(system.grad_h, system.x))])
        H = np.stack([np.asarray(hess(p)) for p in x.reshape(-1, n)]).reshape(K, P, n, n)
        R = forms["hess_h"]
        assert np.all(R.lo[:, None] <= H + _tol(H)) and np.all(H <= R.hi[:, None] + _tol(H)), f"{name} Hessian"
