"""Systems and barriers that several test files share (import as ``tests.helpers``; conftest puts the root on sys.path)."""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import platform
import socket
import threading

import casadi
import casadi as ca
import numpy as np
import torch

import pcbf_verify
from certify.certificate import certificate_errors
from certify.results import CheckResult, Counterexample
from pcbf_verify.systems import get_system
from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope, box_constraints, soft_min


def periodic_pendulum() -> ControlAffineSystem:
    """A pendulum that may swing over: theta periodic on [-pi, pi], w in [-2, 2]."""
    x = ca.SX.sym("x", 2)
    theta, w = x[0], x[1]
    # h depends on theta only through cos, so it is 2 pi periodic too.
    h = soft_min([(ca.cos(theta) - 0.5) / 0.5, *box_constraints(x, [-1.5], [1.5], [1])], 20.0)
    return ControlAffineSystem(
        name="periodic_pendulum",
        x=x,
        f=ca.vertcat(w, ca.sin(theta)),
        g=ca.vertcat(0, 1),
        h=h,
        state_lo=(-math.pi, -2.0),
        state_hi=(math.pi, 2.0),
        inputs=InputPolytope.box([-1.0], [1.0]),
        state_names=("theta", "omega"),
        input_names=("u",),
        periodic=(True, False),
    )


def braking_stays_safe(system, x0: np.ndarray, u_max: float, dt: float = 5e-3, t_max: float = 20.0,
                       rates: tuple[int, ...] = (1,)) -> np.ndarray:
    """Simulate u_i = -u_max sign(rate_i) with RK4 until every rate has crossed zero; True where S was never left.

    ``rates`` are the states that input i brakes (one per input column); a rate that has crossed zero is held at
    zero with u_i = 0 (|u_i| < u_max) while the others still brake.
    """
    x = x0.copy()
    cols = list(rates)
    sign = np.where(x[:, cols] >= 0, 1.0, -1.0)
    safe = system.in_true_safe_set(x)
    moving = np.ones_like(sign, dtype=bool)
    alive = safe.copy()  # still braking inside S
    for _ in range(int(t_max / dt)):
        if not alive.any():
            break
        idx = np.flatnonzero(alive)  # only the points still braking inside S
        z, uz = x[idx], np.where(moving[idx], -u_max * sign[idx], 0.0)
        k1 = system.dynamics(z, uz)
        k2 = system.dynamics(z + dt / 2 * k1, uz)
        k3 = system.dynamics(z + dt / 2 * k2, uz)
        k4 = system.dynamics(z + dt * k3, uz)
        x[idx] = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        safe[idx] &= system.in_true_safe_set(x[idx])
        # Stopped (rate crossed zero): the state can be held there with |u| < u_max.
        stopped = moving[idx] & (sign[idx] * x[idx][:, cols] <= 0)
        held = x[idx]
        held[:, cols] = np.where(stopped, 0.0, held[:, cols])
        x[idx] = held
        moving[idx] &= ~stopped
        alive[idx] = safe[idx] & moving[idx].any(axis=1)
    assert not alive.any(), "braking did not stop within t_max"
    return safe


def double_integrator_with_a_stable_state() -> ControlAffineSystem:
    """p' = v, v' = u, z' = -z; S = [-5, 5]^2 x [-1, 1]: the kernel is the double integrator's times [-1, 1]."""
    di = get_system("double_integrator")
    x = ca.SX.sym("x", 3)
    h = soft_min(box_constraints(x, [-5, -5, -1], [5, 5, 1], [0, 1, 2]), 20.0)

    def true_safe(z):
        return (np.abs(z[:, 0]) <= 5) & (np.abs(z[:, 1]) <= 5) & (np.abs(z[:, 2]) <= 1)

    def kernel(z):
        return di.in_kernel(z[:, :2]) & (np.abs(z[:, 2]) <= 1)

    return ControlAffineSystem(
        name="di_times_stable",
        x=x,
        f=ca.vertcat(x[1], 0, -x[2]),
        g=ca.vertcat(0, 1, 0),
        h=h,
        state_lo=(-6, -6, -2),
        state_hi=(6, 6, 2),
        inputs=InputPolytope.box([-1], [1]),
        state_names=("p", "v", "z"),
        input_names=("u",),
        true_safe=true_safe,
        kernel=kernel,
        kernel_area=2 * di.kernel_area,
        safe_box=((-5, -5, -1), (5, 5, 1)),
    )


def ball_system(n=5, drift=0.0) -> ControlAffineSystem:
    """x' = d e_1 + u in R^5, |u_i| <= 1, the unit ball: c = -2 d x_1 + 2 sum |x_i| + h, valid iff d <= 1."""
    x = ca.SX.sym("x", n)
    return ControlAffineSystem(
        name="ball5",
        x=x,
        f=ca.vertcat(drift, ca.SX.zeros(n - 1, 1)),
        g=ca.SX.eye(n),
        h=1.0 - ca.sumsqr(x),
        state_lo=(-1.5,) * n,
        state_hi=(1.5,) * n,
        inputs=InputPolytope.box([-1.0] * n, [1.0] * n),
        state_names=tuple(f"x{i}" for i in range(n)),
        input_names=tuple(f"u{i}" for i in range(n)),
        safe_box=((-1.0,) * n, (1.0,) * n),
    )


class HandCertification:
    """A Certification-shaped object built by hand from real evaluations of a barrier (not from certify.run)."""

    def __init__(self, barrier, verdict: str, grid_n: int = 60):
        self.barrier = barrier
        s = barrier.system
        a0, a1 = np.linspace(s.lo[0], s.hi[0], grid_n), np.linspace(s.lo[1], s.hi[1], grid_n + 7)
        g0, g1 = np.meshgrid(a0, a1, indexing="ij")
        pts = np.tile((s.lo + s.hi) / 2, (g0.size, 1))
        pts[:, 0], pts[:, 1] = g0.ravel(), g1.ravel()
        ev = barrier.evaluate(pts)
        worst = int(np.argmin(np.where(ev["h_theta"] >= 0, ev["c"], np.inf)))
        self.worst_x = pts[worst]
        cex = [Counterexample(pts[worst].tolist(), float(ev["h_theta"][worst]), float(ev["c"][worst]), "grid", True)]
        refuted = verdict == "refuted"
        self.verdict = verdict
        self.level = "sound" if verdict == "certified" else None
        self.exit_code = {"certified": 0, "refuted": 1, "inconclusive": 3}[verdict]
        lo = np.array([s.lo[:2], [0.0, s.lo[1]]])
        hi = np.array([[0.0, s.hi[1]], s.hi[:2]])
        self.checks = [
            CheckResult("nlp", "failed" if refuted else "passed", "IPOPT_x from 5 starts", 0.25,
                        {"starts": 5, "failed_solves": 0, "min_c": float(ev["c"][worst])}, cex if refuted else []),
            CheckResult("grid", "failed" if refuted else "passed", "grid & 100% check", 0.5,
                        {"points": int(len(pts)), "nested": {"min_margin": float(ev["c"][worst])}}, [],
                        {"axes": [a0, a1], "h_theta": ev["h_theta"].reshape(g0.shape), "c": ev["c"].reshape(g0.shape)}),
            CheckResult("proof", "inconclusive" if verdict != "certified" else "passed", "budget reached: 1 undecided box",
                        1.0, {"boxes": 3}, [], {"proved": (lo[:1], hi[:1]), "outside": (lo[1:], hi[1:]),
                                                "undecided": (np.array([[-1.0, 1.0]]), np.array([[-0.5, 1.2]]))}),
            CheckResult("statistical", "skipped", "not requested", 0.0),
        ]
        self.cex = cex if refuted else []

    def to_dict(self) -> dict:
        s = self.barrier.system
        return {
            "schema": "pcbf-verify-certificate", "schema_version": 1, "verdict": self.verdict, "level": self.level,
            "exit_code": self.exit_code,
            "claim": {"text": "for all x in X with h_theta(x) >= 0: c(x) >= 0 (50% sure_not)", "margin": 0.0,
                      "level_set": 0.0, "alpha": {"kind": "linear", "gamma": 1.0},
                      "condition": "max_v grad h_theta . (f + g v) + alpha(h_theta) >= m",
                      "domain": {"state_lo": s.lo.tolist(), "state_hi": s.hi.tolist(), "periodic": list(s.periodic)}},
            "model": {"path": "my_model.pt", "sha256": "0" * 64, "kind": "neural", "architecture": {"hidden": [8, 8]}},
            "system": {"ref": s.reference, "name": s.name, "params": s.params, "fingerprint": s.fingerprint,
                       "state_names": list(s.state_names), "input_names": list(s.input_names),
                       "vertices": s.inputs.vertices.tolist(), "safe_set": s.safe_set,
                       "kernel_description": s.kernel_description},
            "checks": [c.to_dict() for c in self.checks], "counterexamples": [c.to_dict() for c in self.cex],
            "coverage": {"area_C": 95.0, "area_S": 100.0, "kernel_area": 59.63, "coverage": 1.0, "leak": 35.4}
            if s.kernel is not None else None,
            "statistical": None, "timings": {"total": 1.75, "nlp": 0.25, "grid": 0.5, "proof": 1.0},
            "seeds": {"seed": 0},
            "versions": {"pcbf_verify": pcbf_verify.__version__, "python": platform.python_version(),
                         "numpy": np.__version__, "torch": torch.__version__, "casadi": casadi.__version__},
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        }


def not_a_scheduler() -> tuple[socket.socket, int]:
    """A TCP server that answers like a web server (what a mistyped port often reaches)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)

    def serve():
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            with conn:
                try:
                    conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n" * 3)
                except OSError:
                    pass

    threading.Thread(target=serve, daemon=True).start()
    return server, server.getsockname()[1]


def points_of_c_and_its_boundary(barrier, count: int, seed: int = 0) -> np.ndarray:
    """Uniform points of X inside C, and as many just inside C's boundary (40 bisections of segments from points of
    C to points outside it): where violations of the condition live."""
    system = barrier.system
    rng = np.random.default_rng(seed)
    x = system.lo + (system.hi - system.lo) * rng.random((count, system.n))
    h_theta = barrier.evaluate(x)["h_theta"]
    inside, outside = x[h_theta >= 0], x[h_theta < 0][:4000]
    a, b = inside[:4000], outside[: min(4000, len(inside))]
    a = a[: len(b)]
    for _ in range(40):
        mid = 0.5 * (a + b)
        in_c = barrier.evaluate(mid)["h_theta"] >= 0
        a, b = np.where(in_c[:, None], mid, a), np.where(in_c[:, None], b, mid)
    return np.concatenate([inside, a])


def condition_by_autograd(barrier, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(h_theta, c) at points from torch's forward pass and autograd, the system's f and g in float64, independently
    of the prover and of the barrier's own gradient code (c = max over U's vertices of grad h_theta . (f + g v)
    + gamma h_theta)."""
    system = barrier.system
    xt = torch.tensor(points, dtype=torch.float64, requires_grad=True)
    y = barrier.network(xt)
    (grad_square,) = torch.autograd.grad((y * y).sum(), xt)
    sv = system.evaluate(points)
    h_theta = sv["h"] - y.detach().numpy() ** 2
    grad = sv["grad_h"] - grad_square.numpy()
    xdot = sv["f"][:, None, :] + np.einsum("nim,vm->nvi", sv["g"], system.inputs.vertices)
    c = np.max(np.einsum("ni,nvi->nv", grad, xdot), axis=1) + barrier.alpha.gamma * h_theta
    return h_theta, c


def assert_sound_committed_report(report) -> None:
    """A committed report folder holds a valid certificate, certified at level sound for its own model.pt, with the
    proof and the edge rule passed and no box undecided."""
    cert = json.loads((report / "certificate.json").read_text())
    assert certificate_errors(cert) == []
    assert (cert["verdict"], cert["level"], cert["exit_code"]) == ("certified", "sound", 0)
    assert cert["model"]["sha256"] == hashlib.sha256((report / "model.pt").read_bytes()).hexdigest()
    checks = {c["name"]: c for c in cert["checks"]}
    assert checks["proof"]["status"] == "passed" and checks["proof"]["figures"]["undecided_boxes"] == 0
    assert checks["edge"]["status"] == "passed"
