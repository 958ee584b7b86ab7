"""Natural-form interval enclosures of a system's f, g, h and of a barrier's h_theta, grad, c_v over boxes.

The system's expressions are bounded by walking their CasADi graphs with ``IntervalBackend``
(every op rounded outward); a barrier asks for them through ``SystemBounds`` and adds its
own part: the network in matrix form (``pcbf_verify.ops.network``) for ``h - MLP^2``, or the
graph of its expression for an analytic barrier.  The prover (certify/prove.py) combines
these natural forms with mean-value forms (certify/interval.py).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from pcbf_verify.graph import Program
from pcbf_verify.interval import Interval, add, idot, intersect, isum, mul, program_bounds, scale, sq, sub, twice

NONSMOOTH_OPS = {ca.OP_FABS, ca.OP_FMIN, ca.OP_FMAX}


def has_nonsmooth(fn: ca.Function) -> bool:
    """Whether an SX function uses |.|, min or max (no derivative everywhere)."""
    return any(fn.instruction_id(k) in NONSMOOTH_OPS for k in range(fn.n_instructions()))


def vertex_fields(system) -> list:
    """f + g v as an (n, 1) SX column for every vertex v of U."""
    return [ca.densify(system.f + ca.mtimes(system.g, ca.DM(v.reshape(-1, 1)))) for v in system.inputs.vertices]


def _second_order_program(name: str, x, outputs: list, *functions: ca.Function) -> Program | None:
    """A program of the outputs, or None when the graphs are non-smooth or have no interval derivative."""
    try:
        fn = ca.Function(name, [x], outputs)
        if any(has_nonsmooth(f) for f in (fn, *functions)):
            return None
        return Program(fn)
    except Exception:  # an op without an interval form: the natural (first-order) form still works
        return None


def _outputs(program: Program | None, order: str, lo, hi, tighter: list[Interval] | None) -> list[Interval]:
    """A higher-order program's output enclosures over boxes, intersected with ``tighter`` where given."""
    if program is None:
        raise ValueError(f"the system has no {order}-order bounds")
    outs = program_bounds(program, lo, hi)
    return outs if tighter is None else [intersect(a, b) for a, b in zip(outs, tighter)]


class SystemBounds:
    """Interval programs of one system per derivative order, built once."""

    def __init__(self, system):
        self.system = system
        x = system.x
        F = vertex_fields(system)
        h = ca.densify(system.h)
        gh = system.grad_h
        self.programs: dict[int, Program | None] = {
            0: Program(ca.Function("sys0", [x], [h])),
            1: Program(ca.Function("sys1", [x], [h, gh, ca.horzcat(*F)])),
        }
        second = [h, gh, ca.horzcat(*F), ca.densify(ca.jacobian(gh, x)), ca.vertcat(*[ca.densify(ca.jacobian(Fv, x)) for Fv in F])]
        self.programs[2] = _second_order_program("sys2", x, second, system.function)
        self._third: Program | None | bool = False  # built on first use (third_order)
        self._fourth: Program | None | bool = False  # built on first use (fourth_order)

    def third_order(self) -> Program | None:
        """The program of the third derivatives of h (n*n, n) and the second of each F_v (k*n*n, n); None when
        the system is not smooth or its graph has no interval form (built once, on first use)."""
        if self._third is False:
            x, n = self.system.x, self.system.n
            hess = ca.densify(ca.jacobian(self.system.grad_h, x))
            t_h = ca.vertcat(*[ca.densify(ca.jacobian(hess[:, i], x)) for i in range(n)])  # row i*n + j, column k
            hf = []
            for Fv in vertex_fields(self.system):
                JF = ca.densify(ca.jacobian(Fv, x))
                hf += [ca.densify(ca.jacobian(JF[:, a], x)) for a in range(n)]  # block v*n + a: rows i, columns b
            self._third = (_second_order_program("sys3", x, [t_h, ca.vertcat(*hf)], self.system.function)
                           if self.smooth else None)
        return self._third

    def fourth_order(self) -> Program | None:
        """The program of the fourth derivatives of h (n^3, n) and the third of each F_v (k*n^3, n), or None."""
        if self._fourth is False:
            x, n = self.system.x, self.system.n
            hess = ca.densify(ca.jacobian(self.system.grad_h, x))
            third = ca.vertcat(*[ca.densify(ca.jacobian(hess[:, i], x))[j, k]
                                 for i in range(n) for j in range(n) for k in range(n)])
            rows = []
            for Fv in vertex_fields(self.system):
                second = ca.vertcat(*[ca.densify(ca.hessian(Fv[i], x)[0])[a, b]
                                      for i in range(n) for a in range(n) for b in range(n)])
                rows.append(ca.densify(ca.jacobian(second, x)))
            outputs = [ca.densify(ca.jacobian(third, x)), ca.vertcat(*rows)]
            self._fourth = _second_order_program("sys4", x, outputs, self.system.function) if self.smooth else None
        return self._fourth

    def fourth(self, lo: np.ndarray, hi: np.ndarray, tighter: list[Interval] | None = None) -> dict[str, Interval]:
        """Enclosures over boxes: fourth_h (K,n,n,n,n) and third_F (K,k,n,n,n,n), [v, i, a, b, c]."""
        q_h, tf = _outputs(self.fourth_order(), "fourth", lo, hi, tighter)
        K, n = np.atleast_2d(lo).shape
        k = self.system.inputs.vertices.shape[0]
        return {"fourth_h": Interval(q_h.lo.reshape(K, n, n, n, n), q_h.hi.reshape(K, n, n, n, n)),
                "third_F": Interval(tf.lo.reshape(K, k, n, n, n, n), tf.hi.reshape(K, k, n, n, n, n))}

    def third(self, lo: np.ndarray, hi: np.ndarray, tighter: list[Interval] | None = None) -> dict[str, Interval]:
        """Enclosures over boxes (K, n): third_h (K,n,n,n) and hess_F (K,k,n,n,n), [v, i, a, b] = d2 F_v,i / dx_a dx_b.

        ``tighter``: other enclosures of the third-order program's outputs (the graph forms' ranges) to intersect."""
        t_h, hf = _outputs(self.third_order(), "third", lo, hi, tighter)
        K, n = np.atleast_2d(lo).shape
        k = self.system.inputs.vertices.shape[0]
        # t_h rows i*n + j, columns k_: d3 h / dx_i dx_j dx_k.  hf rows (v*n + a)*n + i, columns b.
        third_h = Interval(t_h.lo.reshape(K, n, n, n), t_h.hi.reshape(K, n, n, n))
        H = Interval(hf.lo.reshape(K, k, n, n, n), hf.hi.reshape(K, k, n, n, n))  # [v, a, i, b]
        return {"third_h": third_h, "hess_F": Interval(H.lo.transpose(0, 1, 3, 2, 4), H.hi.transpose(0, 1, 3, 2, 4))}

    @property
    def smooth(self) -> bool:
        """Whether second-order bounds (for the mean-value form) exist."""
        return self.programs[2] is not None

    def __call__(self, lo: np.ndarray, hi: np.ndarray, order: int = 1,
                 tighter: list[Interval] | None = None) -> dict[str, Interval]:
        """Enclosures over boxes (K, n): h (K,), and by order grad_h (K,n), F (K,k,n) = f + g v per vertex,
        hess_h (K,n,n), JF (K,k,n,n) = dF_v/dx.  ``tighter``: other enclosures of the program's outputs
        (the graph forms' ranges) to intersect."""
        if order >= 2 and not self.smooth:
            raise ValueError("the system uses non-smooth operations; no second-order bounds")
        outs = program_bounds(self.programs[min(order, 2)], lo, hi)
        if tighter is not None:
            outs = [intersect(a, b) for a, b in zip(outs, tighter)]
        K, n = np.atleast_2d(lo).shape
        k = self.system.inputs.vertices.shape[0]
        res = {"h": outs[0][:, 0, 0]}
        if order >= 1:
            res["grad_h"] = outs[1][:, :, 0]
            F = outs[2]  # (K, n, k)
            res["F"] = Interval(F.lo.transpose(0, 2, 1), F.hi.transpose(0, 2, 1))
        if order >= 2:
            res["hess_h"] = outs[3]
            J = outs[4]  # (K, k*n, n)
            res["JF"] = Interval(J.lo.reshape(K, k, n, n), J.hi.reshape(K, k, n, n))
        return res


def mean_value(at_mid: Interval, deriv: Interval, dx: Interval) -> Interval:
    """at_mid + deriv . dx, the derivative's axis last (dx (K, n) broadcast against it)."""
    shape = (dx.lo.shape[0],) + (1,) * (deriv.lo.ndim - 2) + (dx.lo.shape[1],)
    return add(at_mid, isum(mul(deriv, Interval(dx.lo.reshape(shape), dx.hi.reshape(shape))), -1))


def fgh_bounds(system, lo: np.ndarray, hi: np.ndarray) -> dict[str, Interval]:
    """Enclosures of the system's f (K,n), g (K,n,m), h (K,), grad_h (K,n) over boxes."""
    f, g, h, gh = program_bounds(system.program, lo, hi)
    return {"f": f[:, :, 0], "g": g, "h": h[:, 0, 0], "grad_h": gh[:, :, 0]}


def below_h_bounds(net: list[Interval], sysb: dict[str, Interval], gamma: float, order: int) -> dict[str, Interval]:
    """Enclosures of h_theta = h - N^2 and its condition from enclosures of N (and its derivatives) and the system's.

    ``net`` holds N (K,), by order its gradient (K,n) and Hessian (K,n,n); ``sysb`` what SystemBounds returns.
    """
    N = net[0]
    res = {"h_theta": sub(sysb["h"], sq(N))}
    if order >= 1:
        JN = net[1]
        grad = sub(sysb["grad_h"], twice(mul(N[:, None], JN)))
        res["grad"] = grad
        res["c_v"] = add(idot(grad[:, None, :], sysb["F"], axis=-1), scale(res["h_theta"], gamma)[:, None])
    if order >= 2:
        HN = net[2]
        # Hessian of h_theta = hess h - 2 (JN JN^T + N HN)
        Hd = add(mul(JN[:, :, None], JN[:, None, :]), mul(N[:, None, None], HN))
        Ht = sub(sysb["hess_h"], twice(Hd))  # (K, n, n), symmetric
        # d c_v / d x_a = sum_i Ht[i, a] F_v,i + sum_i JF_v[i, a] grad_i + gamma grad_a
        t1 = idot(Ht[:, None, :, :], sysb["F"][:, :, :, None], axis=2)  # (K, k, n)
        t2 = idot(sysb["JF"], res["grad"][:, None, :, None], axis=2)
        res["grad_c_v"] = add(add(t1, t2), scale(res["grad"], gamma)[:, None, :])
        res["hess_h_theta"] = Ht
    if order >= 3:
        res["hess_c_v"] = _hess_c_v(net, sysb, res, gamma)
    if order >= 4:
        res["third_c_v"] = _third_c_v(net, sysb, res, gamma)
    return res


def _perm(X: Interval, axes: tuple) -> Interval:
    return Interval(X.lo.transpose(axes), X.hi.transpose(axes))


def _third_c_v(net: list[Interval], sysb: dict[str, Interval], res: dict[str, Interval], gamma: float) -> Interval:
    """The third derivatives (K, k, n, n, n) of c_v, from fourth derivatives of h_theta and third of F_v.

    d3 c_v / da db dc = sum_i [Q_iabc F_i + T_iab JF_ic + T_iac JF_ib + T_ibc JF_ia
                               + H_ia HF_ibc + H_ib HF_iac + H_ic HF_iab + g_i TF_iabc] + gamma T_abc.
    """
    N, JN, HN, TN, QN = net[:5]
    J = [JN[(slice(None),) + tuple(slice(None) if j == p else None for j in range(4))] for p in range(4)]

    def h_at(p, q):
        return HN[(slice(None),) + tuple(slice(None) if j in (p, q) else None for j in range(4))]

    def t_at(t):
        return TN[(slice(None),) + tuple(slice(None) if j in t else None for j in range(4))]

    jt = add(add(mul(J[0], t_at((1, 2, 3))), mul(J[1], t_at((0, 2, 3)))),
             add(mul(J[2], t_at((0, 1, 3))), mul(J[3], t_at((0, 1, 2)))))
    hh = add(add(mul(h_at(0, 1), h_at(2, 3)), mul(h_at(0, 2), h_at(1, 3))), mul(h_at(0, 3), h_at(1, 2)))
    half = add(mul(N[:, None, None, None, None], QN), add(jt, hh))  # D4(N^2) / 2
    Q = sub(sysb["fourth_h"], twice(half))  # (K, n, n, n, n) of h_theta
    T, H, g = res["third_h_theta"], res["hess_h_theta"], res["grad"]
    F, JF, HF, TF = sysb["F"], sysb["JF"], sysb["hess_F"], sysb["third_F"]
    out = idot(Q[:, None], F[:, :, :, None, None, None], axis=2)  # (K, k, n, n, n)
    # T_iab JF_ic and its two index rotations
    TJ = idot(T[:, None, :, :, :, None], JF[:, :, :, None, None, :], axis=2)  # [v, a, b, c]
    out = add(out, add(add(TJ, _perm(TJ, (0, 1, 2, 4, 3))), _perm(TJ, (0, 1, 4, 3, 2))))
    # H_ia HF_ibc and its rotations
    HH = idot(H[:, None, :, :, None, None], HF[:, :, :, None, :, :], axis=2)  # [v, a, b, c]
    out = add(out, add(add(HH, _perm(HH, (0, 1, 3, 2, 4))), _perm(HH, (0, 1, 4, 3, 2))))
    out = add(out, idot(g[:, None, :, None, None, None], TF, axis=2))
    return add(out, scale(T, gamma)[:, None])


def _hess_c_v(net: list[Interval], sysb: dict[str, Interval], res: dict[str, Interval], gamma: float) -> Interval:
    """The Hessian (K, k, n, n) of c_v = grad h_theta . F_v + gamma h_theta, from third derivatives.

    d2 c_v / dx_a dx_b = sum_i T_iab F_v,i + H_ia dF_v,i/dx_b + H_ib dF_v,i/dx_a + g_i d2 F_v,i/dx_a dx_b + gamma H_ab
    with g, H, T the gradient, Hessian and third derivatives of h_theta = h - N^2.
    """
    N, JN, HN, TN = net[0], net[1], net[2], net[3]
    # T of N^2 / 2: N T_N + JN_i HN_jk + JN_j HN_ik + JN_k HN_ij
    half = add(add(mul(N[:, None, None, None], TN), mul(JN[:, :, None, None], HN[:, None, :, :])),
               add(mul(JN[:, None, :, None], HN[:, :, None, :]), mul(JN[:, None, None, :], HN[:, :, :, None])))
    T = sub(sysb["third_h"], twice(half))  # (K, n, n, n)
    res["third_h_theta"] = T
    H, g, F, JF, HF = res["hess_h_theta"], res["grad"], sysb["F"], sysb["JF"], sysb["hess_F"]
    t1 = idot(T[:, None, :, :, :], F[:, :, :, None, None], axis=2)  # sum_i T_iab F_i -> (K, k, n, n)
    HJ = idot(H[:, None, :, :, None], JF[:, :, :, None, :], axis=2)  # sum_i H_ia JF_ib -> (K, k, n(a), n(b))
    t2 = add(HJ, _perm(HJ, (0, 1, 3, 2)))
    t3 = idot(g[:, None, :, None, None], HF, axis=2)  # sum_i g_i HF_iab
    return add(add(t1, t2), add(t3, scale(H, gamma)[:, None, :, :]))


class ExpressionBounds:
    """Interval programs of a barrier written as one CasADi expression: h_theta; grad, c_v; grad c_v."""

    def __init__(self, system, expression, grad_expression, gamma: float):
        x = system.x
        e = ca.densify(expression)
        cvec = ca.densify(ca.vertcat(*[ca.dot(grad_expression, F) + gamma * e for F in vertex_fields(system)]))
        self.programs: dict[int, Program | None] = {
            0: Program(ca.Function("ab0", [x], [e])),
            1: Program(ca.Function("ab1", [x], [e, grad_expression, cvec])),
        }
        second = [e, grad_expression, cvec, ca.densify(ca.jacobian(cvec, x))]
        self.programs[2] = _second_order_program("ab2", x, second, system.function)

    @property
    def smooth(self) -> bool:
        return self.programs[2] is not None

    def __call__(self, lo: np.ndarray, hi: np.ndarray, order: int = 1) -> dict[str, Interval]:
        if order >= 2 and not self.smooth:
            raise ValueError("the barrier or system uses non-smooth operations; no second-order bounds")
        outs = program_bounds(self.programs[order], lo, hi)
        res = {"h_theta": outs[0][:, 0, 0]}
        if order >= 1:
            res["grad"] = outs[1][:, :, 0]
            res["c_v"] = outs[2][:, :, 0]
        if order >= 2:
            res["grad_c_v"] = outs[3]  # (K, k, n)
        return res
