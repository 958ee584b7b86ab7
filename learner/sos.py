"""SOS synthesis of a polynomial barrier under input limits (``pcbf-train SYSTEM --method sos``).

The program, in the features z of pcbf_verify.polynomial (plain states normalized to [-1, 1] on X,
angles as s = sin, c = cos with the ideal s^2 + c^2 - 1), with X = {g_j(z) >= 0} and the safe set
S = {s_i(z) >= 0}:

* condition under U (Dai & Permenter 2023, one multiplier per vertex): with SOS lambda_v, sigma_0,

      sum_v lambda_v(z) c_v(z) - sigma_0(z) b(z) - eps  in  Sigma + sum_j tau_j g_j + <ideal>,   eps > 0,

  c_v = grad b . (f + g v) + gamma b.  On {b >= 0} in X this gives sum_v lambda_v c_v >= eps > 0, and since
  every lambda_v >= 0, some c_v > 0: max_v c_v > 0, the vertex condition, strictly.  "max over v >= 0" is a
  disjunction; the multipliers are the state-dependent choice of a vertex, with no partition constraint needed
  (a positive weighted sum has a positive term).  tau_j are SOS, the ideal's multipliers free polynomials.
* containment: s_i - b  in  Sigma + sum_j tau_ij g_j + <ideal>, i.e. b <= s_i on X, so b >= 0 implies
  s_i >= 0.  S here is {h >= 0} when h is polynomial, else the system's safe box shrunk by ``inset`` of its
  half-width (the catalog's h is a soft-min, never polynomial, and {h >= 0} lies just inside the box): the
  certifier then proves {b >= 0} inside {h >= 0} itself (certify/containment.py).  b <= s_i also fixes b's
  scale (no normalization needed; eps > 0 keeps b from the trivial b = 0).
* objective: the mean of min(b, cap) over the points of a grid of S where the current b >= -band (a concave
  surrogate of the volume of {b >= 0}, blind to far points that would pull b up everywhere instead of
  moving its zero level outward).  Where the grid holds fewer than ``least_points`` such points (in 6-D its
  ~2000 points are 4 per axis, and a set near the equilibrium holds none), the points lie instead on rays
  from the equilibrium just outside the current set, and the set's size is measured along the same rays
  (``Rays``).

The bilinear terms are fixed in turn (alternation): the multiplier step fixes b and maximizes eps (trace of the
lambda_v Gram matrices = 1); the barrier step fixes lambda_v, sigma_0 and eps (at ``keep`` eps*) and maximizes
the objective; the current b stays feasible in it.  The start is t (1 - V/rho), V the LQR Lyapunov function of
the linearization at the equilibrium (the centre of S, held by an input u_e strictly inside U: 0 for the
pendulums, the hover thrust for a quadrotor), t the largest scale <= 1 with t (1 - V/rho) <= s_i on X.  The surrogate
can rise while the set shrinks, so the round with the largest set is the result.

Trigonometric systems use the substitution s = sin, c = cos with s^2 + c^2 = 1 rather than a Taylor model: the
pendulums' f is then exactly polynomial in (s, c, omega), with no remainder to bound, and b is a polynomial in
the same features (2 pi periodic in the angle by construction).  The price is one more variable per angle.

Every SDP answer holds only to the solver's tolerance: nothing here certifies anything.  The result is a
``PolynomialBarrier`` that pcbf-certify proves (or refutes) with the interval prover.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import casadi as ca
import cvxpy as cp
import numpy as np
import scipy.linalg
import scipy.special

from learner.sos_program import LinPoly, Program, even_up, monomials
from pcbf_verify.barrier import Alpha
from pcbf_verify.errors import InputError
from pcbf_verify.polynomial import (
    FeatureMap,
    NotPolynomial,
    Poly,
    PolynomialBarrier,
    p_add,
    p_const,
    p_degree,
    p_mul,
    p_scale,
    p_var,
    polynomial_form,
    trig_states,
)
from pcbf_verify.systems.base import ControlAffineSystem


@dataclass(frozen=True)
class SOSConfig:
    degree: int = 4  # of b
    multiplier_degree: int = 2  # of the vertex multipliers lambda_v
    iterations: int = 60  # alternation rounds (each: a multiplier step and a barrier step)
    gamma: float = 1.0
    inset: float = 0.01  # the safe box shrunk by this fraction of its half-width (non-polynomial h)
    cap: float = 0.01  # the objective's truncation level of b (b <= s_i <= 1)
    band: float = 0.1  # the objective sees the points where the current b >= -band
    keep: float = 0.1  # the barrier step keeps this fraction of the multiplier step's eps (strictness)
    points: int = 2000  # objective points: a regular grid of S with about this many
    least_points: int = 50  # ... where fewer of them see the set, rays from the equilibrium measure and grow it
    rays: int = 512  # directions of those rays (``Rays``)
    tolerance: float = 1e-3  # growth over three rounds below which the alternation stops (see ``synthesize``)
    solver: str = "CLARABEL"  # SCS is tried when it fails

    def __post_init__(self):
        if not (isinstance(self.degree, int) and 2 <= self.degree <= 16 and self.degree % 2 == 0):
            raise ValueError("the SOS degree must be an even integer in 2..16")
        if not (isinstance(self.multiplier_degree, int) and 0 <= self.multiplier_degree <= 8
                and self.multiplier_degree % 2 == 0):
            raise ValueError("the multiplier degree must be an even integer in 0..8")
        if not (0 <= self.inset < 0.5 and self.gamma > 0 and self.cap > 0 and self.iterations >= 0):
            raise ValueError("SOS needs 0 <= inset < 0.5, gamma > 0, cap > 0, iterations >= 0")
        if self.solver not in ("CLARABEL", "SCS"):
            raise ValueError("the SOS solver is CLARABEL or SCS")
        if not (isinstance(self.least_points, int) and self.least_points >= 1 and isinstance(self.rays, int)
                and self.rays >= 16):
            raise ValueError("SOS needs least_points >= 1 and at least 16 rays")

    def to_dict(self) -> dict:
        return asdict(self)


# The system in features -----------------------------------------------------------------------

@dataclass
class SOSData:
    """The polynomial data of one system: features, vertex fields F_v (per feature), X, S, the ideal."""

    fmap: FeatureMap
    fields: list  # [vertex][feature] Poly: dz/dt under u = v
    region: list  # X = {g >= 0}
    safe: list  # S = {s >= 0}
    ideal: list
    equilibrium: np.ndarray  # in x
    safe_from: str  # "h" or "safe box"
    equilibrium_input: np.ndarray  # u_e with f(x_e) + g(x_e) u_e = 0, strictly inside U
    # The system's required states: per box, (its faces {g >= 0}, the generators of its fixed coordinates), held
    # by b >= REQUIRED_LEVEL there in every barrier step.
    required: list = field(default_factory=list)

    @property
    def reduced(self) -> tuple:
        """The cosine features (kept to degree <= 1, see ``monomials``)."""
        return tuple(self.fmap.index(i) + 1 for i, t in enumerate(self.fmap.trig) if t)


def _face(fmap: FeatureMap, i: int, lo: float, hi: float) -> Poly | None:
    """lo <= x_i <= hi as one polynomial >= 0 in the features; None for a full turn of an angle."""
    n = fmap.count
    j = fmap.index(i)
    mid, half = (hi + lo) / 2, (hi - lo) / 2
    if fmap.trig[i]:
        if half >= np.pi - 1e-12:
            return None
        # cos(x - mid) - cos(half) >= 0
        return p_add(p_add(p_var(j + 1, n, np.cos(mid)), p_var(j, n, np.sin(mid))), p_const(-np.cos(half), n))
    # 1 - ((x - mid) / half)^2 with x = center + scale z
    y = p_var(j, n, fmap.scale[i] / half, (fmap.center[i] - mid) / half)
    return p_add(p_const(1.0, n), p_mul(y, y), -1.0)


REQUIRED_LEVEL = 1e-3  # b >= this on the required boxes (a tenth of the objective's cap: strict, and room to grow)
# b - REQUIRED_LEVEL + t_k >= 0 on box k with a slack t_k >= 0 that the barrier step's objective charges this much per
# unit: a hard constraint would make the first steps infeasible (the start's multipliers allow little growth), the
# slack lets the alternation grow the set toward the boxes round by round.
REQUIRED_PENALTY = 100.0


def _required_sets(system: ControlAffineSystem, fmap: FeatureMap) -> list[tuple[list, list]]:
    """Per required box: the faces of its free axes (g >= 0) and, for each fixed coordinate, the polynomials that
    vanish there (z_j - value; for an angle s - sin a and c - cos a), as generators of an ideal."""
    n = fmap.count
    out = []
    for lo, hi in zip(*system.required_boxes()):
        faces, fixed = [], []
        for i in range(system.n):
            j = fmap.index(i)
            if hi[i] > lo[i]:
                face = _face(fmap, i, float(lo[i]), float(hi[i]))
                if face is not None:
                    faces.append(face)
            elif fmap.trig[i]:
                fixed += [p_var(j, n, 1.0, -np.sin(lo[i])), p_var(j + 1, n, 1.0, -np.cos(lo[i]))]
            else:
                fixed.append(p_var(j, n, fmap.scale[i], fmap.center[i] - lo[i]))
        out.append((faces, fixed))
    return out


def sos_data(system: ControlAffineSystem, inset: float) -> SOSData:
    """The system as polynomials, or InputError naming the operation that is not polynomial."""
    try:
        # Every periodic state is an angle of the features, also one that f and g do not take sin or cos of:
        # a polynomial in the plain angle is not 2 pi periodic, and the certifier refuses it.
        trig = tuple(t or p for t, p in zip(trig_states(system, [system.f, system.g]), system.periodic))
        fmap = FeatureMap.for_system(system, trig)
        f = polynomial_form(system, system.f, fmap, "f")
        g = polynomial_form(system, system.g, fmap, "g")
    except NotPolynomial as exc:
        raise InputError(f"--method sos needs polynomial f and g (after s = sin, c = cos): {exc}") from None
    n, m = system.n, system.inputs.dim
    fields = []
    for v in system.inputs.vertices:
        xdot = [p_add(f[i], {}) for i in range(n)]
        for i in range(n):
            for k in range(m):
                xdot[i] = p_add(xdot[i], p_scale(g[i + n * k], float(v[k])))
        fz = []
        for i in range(n):
            j = fmap.index(i)
            if fmap.trig[i]:
                fz += [p_mul(p_var(j + 1, fmap.count), xdot[i]), p_mul(p_var(j, fmap.count, -1.0), xdot[i])]
            else:
                fz.append(p_scale(xdot[i], 1.0 / fmap.scale[i]))
        fields.append(fz)
    region = [p for p in (_face(fmap, i, system.lo[i], system.hi[i]) for i in range(n)) if p is not None]
    try:
        safe, safe_from = [polynomial_form(system, system.h, fmap, "h")[0]], "h"
    except NotPolynomial as exc:
        if system.safe_box is None:
            raise InputError(f"--method sos needs a polynomial h or a safe box: {exc}") from None
        lo, hi = system.safe_set_bounds()
        lo, hi = np.maximum(lo, system.lo), np.minimum(hi, system.hi)
        half = (hi - lo) / 2
        safe = [p for p in (_face(fmap, i, lo[i] + inset * half[i], hi[i] - inset * half[i]) for i in range(n))
                if p is not None]
        safe_from = "safe box"
    xe, ue = _equilibrium(system)
    return SOSData(fmap, fields, region, safe, fmap.ideal(), xe, safe_from, ue, _required_sets(system, fmap))


def _equilibrium(system: ControlAffineSystem) -> tuple[np.ndarray, np.ndarray]:
    """(x_e, u_e): the centre of the safe box (or of X) and an input u_e strictly inside U that holds it there.

    u_e solves g(x_e) u = -f(x_e) in least squares (u = 0 where f(x_e) = 0 and 0 is inside U, as for an
    unactuated rest; the hover thrust of a quadrotor otherwise); a residual above 1e-9 or a u_e on or outside
    U's boundary is refused: the LQR start needs an equilibrium the inputs can hold with room to spare.
    """
    lo, hi = system.safe_set_bounds()
    xe = (np.maximum(lo, system.lo) + np.minimum(hi, system.hi)) / 2
    ev = system.evaluate(xe[None, :])
    f0, g0 = ev["f"][0], ev["g"][0].reshape(system.n, system.m)
    ue = np.linalg.lstsq(g0, -f0, rcond=None)[0]  # exactly 0 where f(x_e) = 0
    residual = float(np.max(np.abs(f0 + g0 @ ue)))
    if residual > 1e-9 or not np.all(system.inputs.A @ ue <= system.inputs.b - 1e-9):
        raise InputError(f"--method sos starts from the linearization at the centre of S, {xe.tolist()}, which must "
                         "be an equilibrium held by an input strictly inside U (f + g u = 0 has "
                         + (f"the nearest solution u = {np.round(ue, 6).tolist()} on or outside U)" if residual <= 1e-9
                            else f"no solution: residual {residual:.3g})"))
    return xe, ue


# The start: a level set of the LQR Lyapunov function ------------------------------------------

def lqr_quadratic(system: ControlAffineSystem, data: SOSData) -> Poly:
    """V = y^T P y in the features, y the state offset from the equilibrium over the box half-widths.

    An angle's offset enters as sin(x - x_e) and its square as 2 - 2 cos(x - x_e) (both exact
    in s and c, and equal to the offset to second order).
    """
    fmap, xe, n = data.fmap, data.equilibrium, system.n
    closed = system.f + ca.mtimes(system.g, ca.DM(data.equilibrium_input.reshape(-1, 1)))  # the field at the holding input u_e
    A = np.asarray(ca.Function("A", [system.x], [ca.jacobian(closed, system.x)])(xe), dtype=float)
    B = np.asarray(ca.Function("B", [system.x], [system.g])(xe), dtype=float).reshape(n, -1)
    D = np.diag(fmap.scale)
    Ay, By = np.linalg.solve(D, A @ D), np.linalg.solve(D, B)
    P = scipy.linalg.solve_continuous_are(Ay, By, np.eye(n), np.eye(By.shape[1]))
    nv = fmap.count

    def offset(i: int) -> Poly:
        j = fmap.index(i)
        if fmap.trig[i]:
            return p_scale(p_add(p_var(j, nv, np.cos(xe[i])), p_var(j + 1, nv, -np.sin(xe[i]))), 1.0 / fmap.scale[i])
        return p_var(j, nv, 1.0, (fmap.center[i] - xe[i]) / fmap.scale[i])

    V: Poly = {}
    for i in range(n):
        for k in range(n):
            if i == k and fmap.trig[i]:
                j = fmap.index(i)
                term = p_scale(p_add(p_const(2.0, nv), p_add(p_var(j + 1, nv, 2 * np.cos(xe[i])),
                                                             p_var(j, nv, 2 * np.sin(xe[i]))), -1.0), 1.0 / fmap.scale[i] ** 2)
            else:
                term = p_mul(offset(i), offset(k))
            V = p_add(V, p_scale(term, float(P[i, k])))
    return V


# The two steps of the alternation -------------------------------------------------------------

def _condition(b: LinPoly, data: SOSData, vertex: int, gamma: float) -> LinPoly:
    """c_v(b) = grad b . F_v + gamma b (F_v the feature field under u = v)."""
    out = b.scale(gamma)
    for j, F in enumerate(data.fields[vertex]):
        if F:
            out = out + b.deriv(j) * LinPoly.known(F)
    return out


@dataclass
class Degrees:
    barrier: int
    multiplier: int
    condition: int  # of the whole condition polynomial (even)
    sigma: int

    @classmethod
    def of(cls, data: SOSData, degree: int, multiplier: int) -> Degrees:
        field_degree = max((p_degree(F) for fz in data.fields for F in fz if F), default=0)
        c = max(degree, degree - 1 + field_degree)
        total = even_up(multiplier + c)
        return cls(degree, multiplier, total, max(total - degree, 0))


def _at(points_z: np.ndarray, basis: list) -> np.ndarray:
    """Monomial values (N, len(basis)) at feature points."""
    E = np.array(basis, dtype=float)
    return np.prod(points_z[:, None, :] ** E[None, :, :], axis=2)


def multiplier_step(b: Poly, data: SOSData, deg: Degrees, gamma: float, solver: str) -> tuple[dict, dict]:
    """With b fixed: lambda_v, sigma_0 maximizing eps (sum of the lambda_v traces = 1)."""
    nvar = data.fmap.count
    prog = Program(nvar, data.reduced)
    lam = [prog.sos(deg.multiplier) for _ in data.fields]
    sig_block, sigma = prog.sos(deg.sigma)
    eps_block, eps = prog.scalar()
    bk = LinPoly.known(b)
    cond = LinPoly()
    for v, (_, lv) in enumerate(lam):
        cond = cond + lv * _condition(bk, data, v, gamma)
    prog.in_quadratic_module(cond - sigma * bk - eps, deg.condition, data.region, data.ideal)
    prog.constraints.append(sum(cp.trace(prog.blocks[blk]) for blk, _ in lam) == 1)
    values, figures = prog.solve(cp.Maximize(prog.blocks[eps_block][0]), solver)
    mult = {"b": b, "lambda": [lv.value(values) for _, lv in lam], "sigma": sigma.value(values),
            "eps": float(values[eps_block][0])}
    return mult, figures


def containment_scale(b: Poly, data: SOSData, deg: Degrees, solver: str) -> float:
    """The largest t in [0, 1] with s_i - t b in the quadratic module of X for every i (so t b >= 0 implies S)."""
    prog = Program(data.fmap.count, data.reduced)
    t_block, t = prog.scalar(nonneg=True)
    for s in data.safe:
        prog.in_quadratic_module(LinPoly.known(s) - t * LinPoly.known(b), even_up(max(deg.barrier, p_degree(s))),
                                 data.region, data.ideal)
    prog.constraints.append(prog.blocks[t_block] <= 1)
    values, _ = prog.solve(cp.Maximize(prog.blocks[t_block][0]), solver)
    return float(values[t_block][0])


def barrier_step(mult: dict, data: SOSData, deg: Degrees, gamma: float, objective_z: np.ndarray, cap: float,
                 keep: float, solver: str) -> tuple[Poly, dict]:
    """With lambda_v, sigma_0 fixed: b of degree ``deg.barrier`` maximizing mean min(b, cap) over the points.

    The points are ``objective_points_for``'s, near or inside the current set.  (One step of the alternation:
    the fixed multipliers, the program's data and degrees, and the step's settings, each read once here;
    bundling them would only rename SOSConfig's fields.)
    """
    nvar = data.fmap.count
    prog = Program(nvar, data.reduced)
    b = prog.free(deg.barrier, reduced=True)
    b_block = len(prog.blocks) - 1
    cond = LinPoly()
    for v, lv in enumerate(mult["lambda"]):
        cond = cond + LinPoly.known(lv) * _condition(b, data, v, gamma)
    eps_fixed = keep * mult["eps"]
    prog.in_quadratic_module(cond - LinPoly.known(mult["sigma"]) * b - LinPoly.known(p_const(eps_fixed, nvar)),
                             deg.condition, data.region, data.ideal)
    for s in data.safe:
        prog.in_quadratic_module(LinPoly.known(s) - b, even_up(max(deg.barrier, p_degree(s))), data.region, data.ideal)
    slacks = []
    for faces, fixed in data.required:  # the required states inside {b >= 0}: b - level + t_k >= 0 on each box
        t_block, t = prog.scalar(nonneg=True)
        slacks.append(t_block)
        prog.in_quadratic_module(b - LinPoly.known(p_const(REQUIRED_LEVEL, nvar)) + t, even_up(deg.barrier),
                                 data.region + faces, data.ideal + fixed)
    basis = monomials(nvar, deg.barrier, data.reduced)
    coef = prog.blocks[b_block]
    phi = _at(objective_z, basis)
    objective = cp.sum(cp.minimum(phi @ coef, cap)) / len(phi)
    if slacks:
        objective = objective - REQUIRED_PENALTY * cp.sum(cp.hstack([prog.blocks[k][0] for k in slacks]))
    values, figures = prog.solve(cp.Maximize(objective), solver)
    return b.value(values), figures


# The synthesis --------------------------------------------------------------------------------

class SynthesisError(RuntimeError):
    """The SOS program found no barrier (no feasible start, or no solver succeeded)."""


@dataclass
class SOSResult:
    barrier: PolynomialBarrier  # the round's with the largest set (figures["best_round"])
    history: dict  # per alternation round: objective, eps, the set's share of the safe box (fraction_of_S: the grid's
    # where it resolves the set, else the rays'; both as fraction_grid, fraction_rays), points_from, seconds
    figures: dict  # SDP sizes (largest step), solver seconds, total seconds, degrees, where S came from
    iterates: list  # b of every round (Poly), the start first: larger eps, smaller sets, toward the start
    fmap: FeatureMap
    gamma: float

    def barrier_at(self, k: int) -> PolynomialBarrier:
        """The barrier of round k (0: the start)."""
        return _as_barrier(self.barrier.system, self.fmap, self.iterates[k], self.gamma)


def _as_barrier(system, fmap: FeatureMap, b: Poly, gamma: float) -> PolynomialBarrier:
    exps = np.array(list(b), dtype=np.int64).reshape(-1, fmap.count)
    return PolynomialBarrier(system, fmap, exps, np.array(list(b.values()), dtype=np.float64), Alpha(gamma=gamma))


def _safe_box(system: ControlAffineSystem) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = system.safe_set_bounds()
    return np.maximum(lo, system.lo), np.minimum(hi, system.hi)


def objective_points(system: ControlAffineSystem, data: SOSData, count: int) -> np.ndarray:
    """A grid of the safe box (cell centres, about ``count`` points), in features."""
    lo, hi = _safe_box(system)
    k = max(2, int(round(count ** (1 / system.n))))
    axes = [a + (np.arange(k) + 0.5) * (b - a) / k for a, b in zip(lo, hi)]
    x = np.stack([m.ravel() for m in np.meshgrid(*axes, indexing="ij")], axis=1)
    return data.fmap.numpy(x)


def _value(b: Poly, points_z: np.ndarray) -> np.ndarray:
    """b at feature points (N,)."""
    return _at(points_z, list(b)) @ np.array(list(b.values()))


class Rays:
    """Rays from the equilibrium through the safe box: a size measure and objective points that see a small set.

    A grid of about ``SOSConfig.points`` points has 4 points per axis in 6-D, none of them at the equilibrium,
    so a set much smaller than the box holds none of them (the ninth session's planar quadrotor: the
    objective's filter kept no point, and the fraction of S's grid stayed 0 in every round).  Along ``count``
    directions d, uniform on the sphere in the box's half-widths (x = x_e + r diag(half) d), the set's radius
    r(d) is the first zero of b (on ``steps`` radii to the box's face, refined by bisection), and

        vol {b >= 0} / vol(box) = E_d[r(d)^n] vol(unit n-ball) / 2^n

    exactly for a set star-shaped about x_e (the LQR start and its growth are; for another set it measures
    the star-shaped part).  The objective points lie just outside the set along the same rays, where raising
    b moves the zero level outward.
    """

    def __init__(self, system: ControlAffineSystem, data: SOSData, count: int, seed: int = 0, steps: int = 128):
        lo, hi = _safe_box(system)
        self.system, self.data, self.steps = system, data, steps
        self.centre, self.half = data.equilibrium, (hi - lo) / 2
        rng = np.random.default_rng(seed)
        d = rng.normal(size=(count, system.n))
        self.directions = d / np.linalg.norm(d, axis=1, keepdims=True)
        # The radius at which each ray leaves the box (the equilibrium lies strictly inside it).
        with np.errstate(divide="ignore"):
            up = np.where(self.directions > 0, (hi - self.centre) / self.half / self.directions, np.inf)
            down = np.where(self.directions < 0, (lo - self.centre) / self.half / self.directions, np.inf)
        self.edge = np.minimum(up, down).min(axis=1)
        self.ball = np.pi ** (system.n / 2) / scipy.special.gamma(system.n / 2 + 1) / 2 ** system.n

    def states(self, radii: np.ndarray) -> np.ndarray:
        """States x_e + r diag(half) d for radii (count,) or (count, k): (count * k, n)."""
        radii = np.asarray(radii, dtype=float).reshape(len(self.directions), -1)
        x = self.centre + radii[:, :, None] * (self.directions * self.half)[:, None, :]
        return x.reshape(-1, self.system.n)

    def radii(self, b: Poly) -> np.ndarray:
        """r(d) per ray: 0 where b(x_e) < 0, the box's face where b >= 0 along the whole ray."""
        fmap = self.data.fmap
        if _value(b, fmap.numpy(self.centre[None, :]))[0] < 0:
            return np.zeros(len(self.directions))
        t = np.linspace(0.0, 1.0, self.steps + 1)[None, 1:] * self.edge[:, None]
        vals = _value(b, fmap.numpy(self.states(t))).reshape(t.shape)
        neg = vals < 0
        first = np.where(neg.any(axis=1), neg.argmax(axis=1), -1)
        lo = np.where(first > 0, t[np.arange(len(t)), np.maximum(first - 1, 0)], 0.0)
        hi = np.where(first >= 0, t[np.arange(len(t)), np.maximum(first, 0)], self.edge)
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            inside = _value(b, fmap.numpy(self.states(mid))) >= 0
            lo, hi = np.where(inside & (first >= 0), mid, lo), np.where(~inside & (first >= 0), mid, hi)
        return np.where(first >= 0, lo, self.edge)

    def fraction(self, b: Poly) -> float:
        """The estimate of vol {b >= 0} / vol(safe box) above."""
        return float(np.mean(self.radii(b) ** self.system.n) * self.ball)

    def points(self, b: Poly, factors=(1.05, 1.15, 1.3, 1.5)) -> np.ndarray:
        """Feature points at ``factors`` times each ray's radius, those still inside the box (factors > 1: outside)."""
        r = self.radii(b)
        radii = r[:, None] * np.asarray(factors)[None, :]
        keep = (radii < self.edge[:, None]).ravel() & (np.repeat(r, len(factors)) > 0)
        return self.data.fmap.numpy(self.states(radii)[keep])


def objective_points_for(b: Poly, grid_z: np.ndarray, rays: Rays, band: float, least: int) -> tuple[np.ndarray, str]:
    """The barrier step's points for the current b: the grid's points with b >= -band (far ones would pull b up
    everywhere instead of growing the set), or, where fewer than ``least`` of them are left (a set the grid
    cannot resolve), the rays' points just outside the set; and which of the two ("grid" or "rays")."""
    near = grid_z[_value(b, grid_z) >= -band]
    if len(near) >= least:
        return near, "grid"
    ray_z = rays.points(b)
    if len(ray_z) == 0:  # the set fills the box along every ray: no point outside it to push at
        return (near if len(near) else grid_z), "grid"
    return np.concatenate([near, ray_z]), "rays"


def set_size(b: Poly, grid_z: np.ndarray, rays: Rays, least: int) -> tuple[float, bool, float, float]:
    """(size, whether it is the grid's, grid fraction, ray fraction): the share of the safe box in {b >= 0},
    from the grid where at least ``least`` of its points lie in the set, else from the rays (``Rays``)."""
    grid = float(np.mean(_value(b, grid_z) >= 0))
    ray = rays.fraction(b)
    on_grid = grid * len(grid_z) >= least
    return (grid if on_grid else ray), on_grid, grid, ray


def _required_points(system: ControlAffineSystem, data: SOSData) -> np.ndarray:
    """512 samples of the required boxes (their corners first) in features, drawn once for every round's test.

    A sampled test chooses the round; the certifier proves the boxes inside the set (check ``required``).
    """
    return data.fmap.numpy(system.sample_required(np.random.default_rng(17), 512))


def _start(system, data, deg, gamma, solver) -> tuple[Poly, dict, dict]:
    """b_0 = t (1 - V / rho) for the largest rho in a decreasing list whose multiplier step has eps > 0.

    t is the largest scale (<= 1) with b_0 <= s_i on X (``containment_scale``), which the barrier step keeps.
    """
    V = lqr_quadratic(system, data)
    nvar = data.fmap.count
    for rho in (1.0, 0.3, 0.1, 0.03, 0.01, 0.003, 0.001):
        b0 = p_add(p_const(1.0, nvar), p_scale(V, -1.0 / rho))
        try:
            t = containment_scale(b0, data, deg, solver)
            if t <= 1e-9:
                continue
            b0 = p_scale(b0, t)
            mult, figures = multiplier_step(b0, data, deg, gamma, solver)
        except RuntimeError:
            continue
        if mult["eps"] > 1e-7:
            return b0, mult, {**figures, "rho": rho}
    raise SynthesisError(f"SOS found no feasible start on '{system.name}' (LQR level sets down to rho = 0.001)")


def synthesize(system: ControlAffineSystem, config: SOSConfig | None = None, say=None) -> SOSResult:
    """Alternate the multiplier and barrier steps from the LQR start; the result is the round with the largest set."""
    config = config or SOSConfig()
    t0 = time.perf_counter()
    data = sos_data(system, config.inset)
    deg = Degrees.of(data, config.degree, config.multiplier_degree)
    points = objective_points(system, data, config.points)
    rays = Rays(system, data, config.rays)
    b, mult, figures = _start(system, data, deg, config.gamma, config.solver)
    solver_seconds = figures["solve_seconds"]
    sizes = {k: figures[k] for k in ("psd_blocks", "largest_block", "scalar_unknowns", "equalities")}
    history: dict = {"objective": [], "eps": [], "fraction_of_S": [], "fraction_grid": [], "fraction_rays": [],
                     "points_from": [], "seconds": []}
    iterates = [b]
    best = None
    for it in range(config.iterations):
        try:
            near, source = objective_points_for(b, points, rays, config.band, config.least_points)
            b_new, fig_b = barrier_step(mult, data, deg, config.gamma, near, config.cap, config.keep, config.solver)
            mult_new, fig_m = multiplier_step(b_new, data, deg, config.gamma, config.solver)
        except RuntimeError as exc:
            if say is not None:
                say(f"sos round {it + 1}: {exc}; the last barrier stands")
            break  # the last pair that solved stands
        solver_seconds += fig_b["solve_seconds"] + fig_m["solve_seconds"]
        for key in sizes:
            sizes[key] = max(sizes[key], fig_b[key], fig_m[key])
        if mult_new["eps"] <= 1e-9:
            break
        objective = float(np.mean(np.minimum(_value(b_new, near), config.cap)))
        size, on_grid, grid, ray = set_size(b_new, points, rays, config.least_points)
        history["objective"].append(objective)
        history["eps"].append(mult_new["eps"])
        history["fraction_of_S"].append(size)
        history["fraction_grid"].append(grid)
        history["fraction_rays"].append(ray)
        history["points_from"].append(source)
        history["seconds"].append(time.perf_counter() - t0)
        if say is not None:
            say(f"sos round {it + 1} ({fig_b['solver']} {fig_b['solve_seconds']:.2f} s, {fig_m['solve_seconds']:.2f} s): objective {objective:.5f} "
                f"on {len(near)} {source} points, eps {mult_new['eps']:.3g}, {{b >= 0}} holds {100 * grid:.1f}% of S's grid, "
                f"{100 * ray:.3g}% of the safe box along {len(rays.directions)} rays")
        b, mult, best = b_new, mult_new, objective
        iterates.append(b)
        frac = history["fraction_of_S"]
        # Grown by less than ``tolerance`` in three rounds: of the box on the grid (two of its points), else
        # relative to the set's size (the rays' estimate is continuous, and a 6-D set is a tiny share of the box).
        if len(frac) > 3 and frac[-1] - frac[-4] < config.tolerance * (1.0 if on_grid else frac[-4]):
            break
    if best is None and config.iterations > 0:
        raise SynthesisError(f"the SOS barrier step failed from the start on '{system.name}'")
    # The surrogate objective can still rise while the set shrinks: the round with the largest set is the result,
    # among the rounds whose set holds the system's required states (at their samples), if any does.
    best_round = int(np.argmax(history["fraction_of_S"])) + 1 if history["fraction_of_S"] else 0
    if data.required:
        points_req = _required_points(system, data)
        holds = [bool(np.all(_value(b_k, points_req) >= 0)) for b_k in iterates[1:]]
    if data.required and any(holds):
        best_round = 1 + max((k for k in range(len(holds)) if holds[k]), key=lambda k: history["fraction_of_S"][k])
    barrier = _as_barrier(system, data.fmap, iterates[best_round], config.gamma)
    figures = {**sizes, "solver_seconds": solver_seconds, "seconds": time.perf_counter() - t0,
               "degree": deg.barrier, "multiplier_degree": deg.multiplier, "condition_degree": deg.condition,
               "safe_set_from": data.safe_from, "start_rho": figures["rho"], "rounds": len(history["objective"]),
               "best_round": best_round}
    return SOSResult(barrier, history, figures, iterates, data.fmap, config.gamma)
