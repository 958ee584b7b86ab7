"""Barriers: one interface, every form of h_theta that the certifier, the filters and the loop ask for.

``Barrier`` is what every consumer sees: values and gradients (numpy), the condition
c(x) = max_v grad h_theta . (f + g v) + alpha(h_theta), a CasADi expression, natural-form
interval bounds over boxes, and the facts a consumer may use instead of a type check
(``below_h``: h_theta <= h everywhere, so C lies in S; ``network_form``: the network that
a fast evaluator can run in matrix form).  Kinds: ``NeuralBarrier`` (h - MLP^2, the PCBF)
and ``AnalyticBarrier`` (a CasADi expression, for tests, filters and hand-written barriers).
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np
import torch
from torch import nn

from pcbf_verify.bounds import ExpressionBounds, SystemBounds, below_h_bounds, has_nonsmooth, mean_value
from pcbf_verify.graph import Program, evaluate_numpy
from pcbf_verify.interval import Interval, down, intersect, up
from pcbf_verify.ops import ACTIVATIONS as _OPS
from pcbf_verify.ops import get_activation
from pcbf_verify.ops.graph_forms import graph_ranges, system_forms
from pcbf_verify.ops.linear import LinearBounds, barrier_linear_bounds, box_frame
from pcbf_verify.ops.network import (
    feature_count,
    features_and_jacobian_torch,
    features_casadi,
    features_interval,
    features_torch,
    flatten_weights,
    mlp_and_jacobian_torch,
    mlp_casadi,
    mlp_interval,
    mlp_torch,
    output_activation,
)
from pcbf_verify.systems.base import ControlAffineSystem
from pcbf_verify.systems.periodic import not_periodic_in

ACTIVATIONS = _OPS  # name -> Activation (pcbf_verify.ops): the one definition of each
GRAPH_FORMS = True  # linear forms of the system's graph beside its mean-value forms (pcbf_verify.ops.graph_forms)
CENTRED_ORDER = 2  # network enclosures of this order and above also use per-layer mean-value forms (ops.network)
# ... for graphs of at most this many instructions: the walk costs per node and box, and a system whose h holds a
# network (tests/certify/test_prove.py: 2 899 boxes in 60 s with it, against about 2 000 a second without) pays more
# than the tighter forms save.  The catalog's second-order programs have 101-600 instructions (the quadrotor: 5 163).
GRAPH_FORMS_MAX_INSTRUCTIONS = 1000


@dataclass(frozen=True)
class Alpha:
    """Extended class-K function alpha(s) = gamma * s (linear, the default)."""

    gamma: float = 1.0
    kind: str = "linear"

    def __post_init__(self):
        if self.kind != "linear":
            raise ValueError(f"unknown alpha kind '{self.kind}' (supported: linear)")
        if not (np.isfinite(self.gamma) and self.gamma > 0):
            raise ValueError("alpha needs a finite gamma > 0")

    def __call__(self, s):
        return self.gamma * s

    def to_dict(self) -> dict:
        return {"kind": self.kind, "gamma": float(self.gamma)}


@dataclass(frozen=True)
class NetworkForm:
    """What a matrix-form evaluator needs of h - MLP(x~)^2: float64 layers and the feature map."""

    weights: list  # [(W, b)] float64 arrays per layer
    activation: str
    center: np.ndarray
    scale: np.ndarray
    periodic: tuple[bool, ...]
    output: str = "linear"  # the output layer: plain or softplus (pcbf_verify.ops.network.OUTPUTS)


class Barrier(ABC):
    """h_theta over a system with its alpha: every form a consumer needs, behind one interface."""

    kind: ClassVar[str]
    below_h: ClassVar[bool] = False  # h_theta <= h everywhere (C inside S; h < 0 decides "outside C")
    # The certificate claims C inside {h >= 0} although h_theta is not below h: a proof of it must run.
    claims_inside_s: ClassVar[bool] = False
    system: ControlAffineSystem
    alpha: Alpha

    @abstractmethod
    def value_and_grad(self, x: np.ndarray, system_values: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """h_theta (N,) and its gradient (N, n) at states x (N, n), float64.

        ``system_values`` is ``system.evaluate(x)`` when the caller has it (a barrier built on h reuses it).
        """

    @abstractmethod
    def casadi_expression(self, x=None):
        """h_theta as a scalar CasADi expression of the state symbol (or of ``x``)."""

    @abstractmethod
    def raw_bounds(self, lo: np.ndarray, hi: np.ndarray, order: int = 1) -> dict[str, Interval]:
        """Natural-form enclosures over boxes (K, n): h_theta; by order grad, c_v (K,k); grad_c_v (K,k,n)."""

    @abstractmethod
    def has_second_order(self) -> bool:
        """Whether ``raw_bounds`` gives order 2 (both the barrier and the system are smooth)."""

    @abstractmethod
    def architecture(self) -> dict:
        """The barrier's description as plain types, for certificates."""

    def smooth(self) -> bool:
        """Whether h_theta is C^1 as written (no |.|, min or max in it): the condition needs grad h_theta."""
        return not has_nonsmooth(ca.Function("h_theta", [self.system.x], [self.casadi_expression()]))

    def not_periodic_state(self) -> str | None:
        """The first state marked periodic in which h_theta is not provably 2 pi periodic (its name), or None.

        The edge rule of X is skipped along a periodic state because its two faces are the same angles; that
        holds only if h_theta takes the same value there.  A network sees sin and cos of the state, but a
        polynomial over the plain angle, or an analytic expression in it, need not: C could then reach the face
        theta = pi and wrap around to theta = -pi, where h_theta < 0.  Proved as for f, g, h (systems.periodic).
        """
        expression = ca.densify(self.casadi_expression())
        for i, periodic in enumerate(self.system.periodic):
            if periodic and not_periodic_in(self.system.x, [("h_theta", expression)], i) is not None:
                return self.system.state_names[i]
        return None

    def network_form(self) -> NetworkForm | None:
        """The network of h - MLP^2 for matrix-form evaluation; None for other kinds."""
        return None

    def linear_bounds(self, lo: np.ndarray, hi: np.ndarray) -> LinearBounds | None:
        """Linear bounds of h_theta and c_v over boxes (a tighter first test for the prover); None if not available."""
        return None

    def parameter_shapes(self) -> list | None:
        """((rows, cols), bias length) per layer when the barrier has weights a solver may swap; else None."""
        return None

    def parameters(self) -> np.ndarray:
        """The flat parameter vector of ``parameter_shapes`` (empty without one)."""
        return np.zeros(0)

    def casadi_parametric(self, layers):
        """h_theta with the weights replaced by ``layers`` (symbolic); only for barriers with parameter shapes."""
        raise TypeError(f"a {self.kind} barrier has no weights to make symbolic")

    def structure_key(self) -> tuple | None:
        """What a parametric export depends on besides the weights (equal keys share one solver); None: never share."""
        return None

    def evaluate(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """h_theta, h, c_v (N, k) and c (N,) at states x (N, n), float64."""
        x = np.asarray(x, dtype=float).reshape(-1, self.system.n)
        ev = self.system.evaluate(x)
        h_theta, grad = self.value_and_grad(x, ev)
        lf = np.einsum("ni,ni->n", grad, ev["f"])
        lg = np.einsum("ni,nim->nm", grad, ev["g"])
        cv = lf[:, None] + lg @ self.system.inputs.vertices.T + self.alpha(h_theta)[:, None]
        return {"h_theta": h_theta, "h": ev["h"], "c_v": cv, "c": cv.max(axis=1) if len(x) else np.zeros(0)}

    def h(self, x: np.ndarray) -> np.ndarray:
        """h_theta at states x (N, n)."""
        return self.value_and_grad(np.asarray(x, dtype=float).reshape(-1, self.system.n))[0]

    def condition(self, x: np.ndarray) -> np.ndarray:
        """c(x) at states x (N, n)."""
        return self.evaluate(x)["c"]


class MLP(nn.Module):
    """Fully connected network with a smooth activation and a scalar output."""

    def __init__(self, in_features: int, hidden: tuple[int, ...], activation: str = "tanh", output: str = "linear"):
        super().__init__()
        get_activation(activation)  # ValueError for an unknown name
        output_activation(output)
        sizes = [in_features, *hidden, 1]
        self.layers = nn.ModuleList(nn.Linear(a, b, dtype=torch.float64) for a, b in zip(sizes[:-1], sizes[1:]))
        self.activation_name = activation
        self.output = output

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return mlp_torch(z, list(self.layers), self.activation_name, self.output)


class NeuralBarrier(nn.Module, Barrier):
    """h_theta = h - MLP(x~)^2 over a system; x~ is x normalized to [-1, 1] on X (sin, cos if periodic)."""

    kind = "neural"
    below_h = True

    def __init__(
        self,
        system: ControlAffineSystem,
        hidden: tuple[int, ...] = (32, 32),
        activation: str = "tanh",
        alpha: Alpha | None = None,
        output: str = "linear",
    ):
        super().__init__()
        self.system = system
        self.alpha = alpha or Alpha()
        self.hidden = tuple(int(w) for w in hidden)
        center = (system.hi + system.lo) / 2
        scale = (system.hi - system.lo) / 2
        self.register_buffer("center", torch.tensor(center, dtype=torch.float64))
        self.register_buffer("scale", torch.tensor(scale, dtype=torch.float64))
        self.periodic = tuple(bool(p) for p in system.periodic)
        self.in_features = feature_count(self.periodic)
        self.mlp = MLP(self.in_features, self.hidden, activation, output)
        self.register_buffer("vertices", torch.tensor(system.inputs.vertices, dtype=torch.float64))

    @property
    def activation(self) -> str:
        return self.mlp.activation_name

    @property
    def output(self) -> str:
        """The output layer: "linear" (plain) or "softplus" (MLP > 0 everywhere)."""
        return self.mlp.output

    def feature_names(self) -> list[str]:
        names = []
        for name, p in zip(self.system.state_names, self.periodic):
            names += [f"sin({name})", f"cos({name})"] if p else [f"({name}-c)/s"]
        return names

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return features_torch(x, self.center, self.scale, self.periodic)

    def network(self, x: torch.Tensor) -> torch.Tensor:
        """MLP_theta(x~), shape (N,)."""
        return self.mlp(self.features(x))

    def delta(self, x: torch.Tensor) -> torch.Tensor:
        return self.network(x) ** 2

    def network_and_jacobian(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """MLP_theta(x~) (N,) and its Jacobian in x (N, n), in forward mode, layer by layer.

        Forward mode keeps training to one backward pass (no double backward through
        autograd); it is differentiable in theta.
        """
        z, jac = features_and_jacobian_torch(x, self.center, self.scale, self.periodic)
        return mlp_and_jacobian_torch(z, jac, list(self.mlp.layers), self.activation, self.output)

    def network_casadi(self, x=None, weights=None):
        """MLP_theta(x~) as a CasADi expression of the state symbol (or of ``x``); ``weights`` may be symbolic."""
        x = self.system.x if x is None else x
        z = features_casadi(x, self.center.detach().numpy(), self.scale.detach().numpy(), self.periodic)
        return mlp_casadi(z, self.weights() if weights is None else weights, self.activation, self.output)

    def casadi_expression(self, x=None):
        """h_theta = h - MLP^2 as a scalar CasADi expression of the state symbol (or of ``x``)."""
        h = self.system.h if x is None else ca.substitute(self.system.h, self.system.x, x)
        return h - self.network_casadi(x) ** 2

    def h_and_grad(self, x: torch.Tensor, sysvals: dict, create_graph: bool = False):
        """h_theta (N,) and its gradient in x (N, n), from precomputed h and grad h."""
        y, jy = self.network_and_jacobian(x)
        if not create_graph:
            y, jy = y.detach(), jy.detach()
        return sysvals["h"] - y * y, sysvals["grad_h"] - 2 * y[:, None] * jy

    def vertex_conditions(self, x: torch.Tensor, sysvals: dict, create_graph: bool = False,
                          vertices: torch.Tensor | None = None):
        """c_v(x) for every vertex (N, k) and h_theta (N,).

        ``vertices`` (k, m) replaces the input polytope's vertices: only training passes it (the learner's
        homotopy on the input bounds); every check uses the system's own.
        """
        h_theta, grad = self.h_and_grad(x, sysvals, create_graph)
        lf = (grad * sysvals["f"]).sum(dim=1)
        lg = torch.einsum("ni,nim->nm", grad, sysvals["g"])
        V = self.vertices if vertices is None else vertices
        return lf[:, None] + lg @ V.T + self.alpha(h_theta)[:, None], h_theta

    def condition_torch(self, x: torch.Tensor, sysvals: dict, create_graph: bool = False,
                        vertices: torch.Tensor | None = None):
        """c(x) = max_v c_v(x) (N,) and h_theta (N,) (``vertices``: see ``vertex_conditions``)."""
        cv, h_theta = self.vertex_conditions(x, sysvals, create_graph, vertices)
        return cv.max(dim=1).values, h_theta

    # numpy-batched public API -------------------------------------------------

    def system_values(self, x: np.ndarray) -> dict:
        ev = self.system.evaluate(x)
        return {k: torch.as_tensor(v, dtype=torch.float64) for k, v in ev.items()}

    def evaluate(self, x: np.ndarray, chunk: int = 200_000) -> dict[str, np.ndarray]:
        """Float64 evaluation in chunks: h_theta, h, grad, c_v (N,k), c, the best vertex index."""
        x = np.asarray(x, dtype=float).reshape(-1, self.system.n)
        parts = []
        for start in range(0, len(x), chunk):
            xs = x[start : start + chunk]
            sv = self.system_values(xs)
            xt = torch.as_tensor(xs, dtype=torch.float64)
            cv, h_theta = self.vertex_conditions(xt, sv)
            cv = cv.detach().numpy()
            parts.append({"h_theta": h_theta.detach().numpy(), "h": sv["h"].numpy(), "c_v": cv})
        out = {k: np.concatenate([p[k] for p in parts]) if parts else np.zeros(0) for k in ("h_theta", "h", "c_v")}
        out["c"] = out["c_v"].max(axis=1) if len(x) else np.zeros(0)
        return out

    def h(self, x: np.ndarray) -> np.ndarray:
        """h_theta at points x (N, n)."""
        x = np.asarray(x, dtype=float).reshape(-1, self.system.n)
        with torch.no_grad():
            delta = self.delta(torch.as_tensor(x, dtype=torch.float64)).numpy()
        return self.system.h_values(x) - delta

    def value_and_grad(self, x: np.ndarray, system_values: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float).reshape(-1, self.system.n)
        sv = self.system_values(x) if system_values is None else {
            k: torch.as_tensor(v, dtype=torch.float64) for k, v in system_values.items()}
        h_theta, grad = self.h_and_grad(torch.as_tensor(x, dtype=torch.float64), sv)
        return h_theta.detach().numpy(), grad.detach().numpy()

    def scaled_copy(self, scale: float) -> NeuralBarrier:
        """A copy with a smaller network output for ``scale`` < 1: only the last layer changes.

        A plain output is multiplied by ``scale``: h - scale^2 MLP^2.  A softplus output softplus(y) becomes
        softplus(y + ln scale): smaller everywhere (softplus increases), and where it is small (softplus(y) ~ e^y)
        it is the same factor.  Either way the set contains C, and it is a barrier of the same form, so the whole
        certification applies to it unchanged (the loop's scale checks, pcbf_verify.app.loop).
        """
        out = copy.deepcopy(self)
        with torch.no_grad():
            if self.output == "softplus":
                out.mlp.layers[-1].bias.add_(math.log(scale))
            else:
                out.mlp.layers[-1].weight.mul_(scale)
                out.mlp.layers[-1].bias.mul_(scale)
        return out

    def weights(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Float64 (W, b) per layer, for exports."""
        return [(layer.weight.detach().numpy().copy(), layer.bias.detach().numpy().copy()) for layer in self.mlp.layers]

    def network_form(self) -> NetworkForm:
        return NetworkForm(self.weights(), self.activation, self.center.detach().numpy().copy(),
                           self.scale.detach().numpy().copy(), self.periodic, self.output)

    def network_bounds(self, lo: np.ndarray, hi: np.ndarray, order: int = 1) -> list[Interval]:
        """Enclosures of MLP(x~) (K,), and by order its gradient (K, n) and Hessian (K, n, n), over boxes."""
        lo = np.atleast_2d(np.asarray(lo, dtype=float))
        hi = np.atleast_2d(np.asarray(hi, dtype=float))
        form = self.network_form()
        feats = features_interval(lo, hi, form.center, form.scale, form.periodic, order)
        if order < CENTRED_ORDER or np.array_equal(lo, hi):  # at points the mean-value forms add nothing
            return mlp_interval(feats, form.weights, form.activation, order, output=form.output)
        # From the second order on, each layer is also bounded by its mean-value form about the box centres.
        mid = np.minimum(np.maximum(0.5 * (lo + hi), lo), hi)
        centre = features_interval(mid, mid, form.center, form.scale, form.periodic, order)
        dx = Interval(down(lo - mid), up(hi - mid))
        return mlp_interval(feats, form.weights, form.activation, order, centre, dx, output=form.output)

    def _system_bounds(self) -> SystemBounds:
        # Built on first use and kept: the system is frozen, so its programs never change.
        if getattr(self, "_sysb", None) is None or self._sysb.system is not self.system:
            self._sysb = SystemBounds(self.system)
        return self._sysb

    def raw_bounds(self, lo: np.ndarray, hi: np.ndarray, order: int = 1) -> dict[str, Interval]:
        lo = np.atleast_2d(np.asarray(lo, dtype=float))
        hi = np.atleast_2d(np.asarray(hi, dtype=float))
        net = self.network_bounds(lo, hi, order)
        sys_box = self._system_third(lo, hi, order >= 4) if order >= 3 else self._system_bounds()(lo, hi, order)
        return below_h_bounds(net, sys_box, float(self.alpha.gamma), order)

    def _system_third(self, lo: np.ndarray, hi: np.ndarray, fourth: bool = False) -> dict[str, Interval]:
        """The system's enclosures up to third order (``fourth``: fourth) over boxes, each intersected with the graph
        forms' range (small graphs) and with its mean-value form about the box centres."""
        sysb = self._system_bounds()
        if np.array_equal(lo, hi):  # at points the graph forms and mean-value forms add nothing
            return {**sysb(lo, hi, 2), **sysb.third(lo, hi), **(sysb.fourth(lo, hi) if fourth else {})}

        def ranges(program, a, b):
            small = GRAPH_FORMS and program is not None and len(program.instructions) <= GRAPH_FORMS_MAX_INSTRUCTIONS
            return graph_ranges(program, a, b) if small else None

        mid = np.minimum(np.maximum(0.5 * (lo + hi), lo), hi)
        box = {**sysb(lo, hi, 2, ranges(sysb.programs[2], lo, hi)),
               **sysb.third(lo, hi, ranges(sysb.third_order(), lo, hi))}
        at = {**sysb(mid, mid, 2), **sysb.third(mid, mid)}
        pairs = [("h", "grad_h"), ("grad_h", "hess_h"), ("hess_h", "third_h"), ("F", "JF"), ("JF", "hess_F")]
        if fourth:
            box.update(sysb.fourth(lo, hi, ranges(sysb.fourth_order(), lo, hi)))
            pairs += [("third_h", "fourth_h"), ("hess_F", "third_F")]
        dx = Interval(down(lo - mid), up(hi - mid))
        for key, deriv in pairs:
            box[key] = intersect(box[key], mean_value(at[key], box[deriv], dx))
        return box

    def has_third_order(self) -> bool:
        """Whether ``raw_bounds`` gives order 3 (Hessians of c_v over boxes, for the second-order form)."""
        return self._system_bounds().third_order() is not None

    def has_fourth_order(self) -> bool:
        """Whether ``raw_bounds`` gives order 4 (third derivatives of c_v, to tighten the Hessians)."""
        return self.has_third_order() and self._system_bounds().fourth_order() is not None

    def has_second_order(self) -> bool:
        return self._system_bounds().smooth

    def linear_bounds(self, lo: np.ndarray, hi: np.ndarray) -> LinearBounds:
        """Linear (CROWN-style) bounds of h_theta and every c_v over boxes (K, n): pcbf_verify.ops.linear."""
        lo = np.atleast_2d(np.asarray(lo, dtype=float))
        hi = np.atleast_2d(np.asarray(hi, dtype=float))
        sysb = self._system_bounds()
        mid, _ = box_frame(lo, hi)
        at_box = sysb(lo, hi, 2 if sysb.smooth else 1)
        small = [p for p in (sysb.programs[2] if sysb.smooth else None, sysb.programs[1])
                 if p is not None and len(p.instructions) <= GRAPH_FORMS_MAX_INSTRUCTIONS]
        forms = system_forms(small[0], lo, hi, self.system.inputs.vertices.shape[0]) if GRAPH_FORMS and small else None
        return barrier_linear_bounds(lo, hi, self.network_form(), at_box, sysb(mid, mid, 1), float(self.alpha.gamma),
                                     forms)

    def smooth(self) -> bool:
        # The network is smooth by construction (tanh, softplus, SiLU); only h can break it.
        return not has_nonsmooth(ca.Function("h", [self.system.x], [self.system.h]))

    def parameter_shapes(self) -> list[tuple[tuple[int, int], int]]:
        return [(tuple(W.shape), b.shape[0]) for W, b in self.weights()]

    def parameters(self) -> np.ndarray:
        return flatten_weights(self.weights())

    def casadi_parametric(self, layers):
        return self.system.h - self.network_casadi(self.system.x, layers) ** 2

    def structure_key(self) -> tuple:
        return (self.system.fingerprint, float(self.alpha.gamma), "neural", self.activation, self.output, self.periodic,
                tuple(self.parameter_shapes()), tuple(self.center.tolist()), tuple(self.scale.tolist()))

    def architecture(self) -> dict:
        return {
            "features": self.feature_names(),
            "periodic": list(self.periodic),
            "in_features": int(self.in_features),
            "hidden": list(self.hidden),
            "activation": self.activation,
            "output": self.output,
        }


class AnalyticBarrier(Barrier):
    """A C^1 barrier written as a CasADi expression of the system's state symbol ``x``.

    Certified by the same checks as a learned one; its set may reach outside S (no ``below_h``).
    """

    kind = "analytic"

    def __init__(self, system: ControlAffineSystem, expression, alpha: Alpha | None = None, name: str = "analytic"):
        if expression.shape != (1, 1):
            raise ValueError("the barrier expression must be scalar")
        self.system = system
        self.alpha = alpha or Alpha()
        self.name = name
        self.expression = expression
        self.grad_expression = ca.densify(ca.gradient(expression, system.x))
        self.function = ca.Function("h_theta", [system.x], [ca.densify(expression), self.grad_expression])
        self.program = Program(self.function)
        self._bounds: ExpressionBounds | None = None

    def casadi_expression(self, x=None):
        return self.expression if x is None else ca.substitute(self.expression, self.system.x, x)

    def value_and_grad(self, x: np.ndarray, system_values: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        h, grad = evaluate_numpy(self.program, np.asarray(x, dtype=float).reshape(-1, self.system.n))
        return h[:, 0, 0], grad[:, :, 0]

    def _expression_bounds(self) -> ExpressionBounds:
        if self._bounds is None:
            self._bounds = ExpressionBounds(self.system, self.expression, self.grad_expression, float(self.alpha.gamma))
        return self._bounds

    def raw_bounds(self, lo: np.ndarray, hi: np.ndarray, order: int = 1) -> dict[str, Interval]:
        lo = np.atleast_2d(np.asarray(lo, dtype=float))
        hi = np.atleast_2d(np.asarray(hi, dtype=float))
        return self._expression_bounds()(lo, hi, order)

    def has_second_order(self) -> bool:
        return self._expression_bounds().smooth

    def architecture(self) -> dict:
        return {"expression": str(self.expression), "name": self.name}
