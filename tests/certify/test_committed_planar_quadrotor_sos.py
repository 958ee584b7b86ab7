"""The committed planar quadrotor report (reports/planar_quadrotor_sos/): a sound certificate of a 6-state set.

Checked against the model file independently of the prover: the condition at points of C recomputed from the
stored monomials (central differences of b, the system's f and g in float64, every vertex of U), and C inside S
by the system's own indicator.  A prover that certified an invalid barrier would fail here wherever the samples
hit its violations; the points concentrate near the boundary of C, where violations live.
"""

import hashlib
import json
from pathlib import Path

import numpy as np

from certify.certificate import certificate_errors
from pcbf_verify.checkpoint import load_model

REPORT = Path(__file__).resolve().parents[2] / "reports" / "planar_quadrotor_sos"


def _condition(barrier, x: np.ndarray) -> np.ndarray:
    """max_v grad b . (f + g v) + gamma b at x, with grad b by central differences of the polynomial."""
    system = barrier.system
    step = 1e-6 * (system.hi - system.lo)
    grad = np.stack([(barrier.h(x + np.eye(system.n)[i] * step[i]) - barrier.h(x - np.eye(system.n)[i] * step[i]))
                     / (2 * step[i]) for i in range(system.n)], axis=1)
    ev = system.evaluate(x)
    g = ev["g"].reshape(len(x), system.n, system.m)
    xdot = ev["f"][:, None, :] + np.einsum("nim,vm->nvi", g, system.inputs.vertices)
    return np.max(np.einsum("ni,nvi->nv", grad, xdot), axis=1) + barrier.alpha.gamma * barrier.h(x)


def test_the_committed_planar_quadrotor_report_is_a_sound_certificate():
    cert = json.loads((REPORT / "certificate.json").read_text())
    assert certificate_errors(cert) == []
    assert (cert["verdict"], cert["level"], cert["exit_code"]) == ("certified", "sound", 0)
    assert cert["model"]["sha256"] == hashlib.sha256((REPORT / "model.pt").read_bytes()).hexdigest()
    barrier = load_model(REPORT / "model.pt").barrier
    system = barrier.system
    assert barrier.kind == "polynomial" and system.name == "planar_quadrotor" and system.n == 6
    checks = {c["name"]: c for c in cert["checks"]}
    assert checks["proof"]["status"] == "passed" and checks["proof"]["figures"]["undecided_boxes"] == 0
    assert checks["containment"]["status"] == "passed" and checks["edge"]["status"] == "passed"
    # Points of C: uniform in the safe box, and on rays from the hover state just inside the boundary of C.
    rng = np.random.default_rng(0)
    lo, hi = (np.asarray(v, dtype=float) for v in system.safe_box)
    x = lo + (hi - lo) * rng.random((400_000, system.n))
    centre = 0.5 * (lo + hi)
    d = rng.normal(size=(4000, system.n)) * (hi - lo) / 2
    r_lo, r_hi = np.zeros(len(d)), np.full(len(d), 2.0)  # the set lies within 2 half-widths along every ray
    for _ in range(40):  # bisection for the zero of b along each ray, from inside
        mid = 0.5 * (r_lo + r_hi)
        inside = barrier.h(centre + mid[:, None] * d) >= 0
        r_lo, r_hi = np.where(inside, mid, r_lo), np.where(inside, r_hi, mid)
    radius = r_lo
    near = centre + (radius * (1 - 10.0 ** rng.uniform(-6, -1, len(d))))[:, None] * d
    near = near[np.all((near >= system.lo) & (near <= system.hi), axis=1)]  # the claim is about X
    points = np.concatenate([x[barrier.h(x) >= 0], near[barrier.h(near) >= 0]])
    assert len(points) > 3000
    assert np.all(system.true_safe(points))
    # Any certified set lies in the viability kernel, and in (z, z') the kernel lies in the closed-form kernel of
    # z'' in [-g, g] (z'' = cos(phi) (u1 + u2) / m - g with u1 + u2 in [0, 2 m g]): braking at g before floor and
    # ceiling.
    z, vz = points[:, 1], points[:, 4]
    assert np.all(np.where(vz < 0, z - vz**2 / (2 * 9.81), 1.5 - z - vz**2 / (2 * 9.81)) >= 0)
    c = _condition(barrier, points)
    assert np.all(c > 0), f"{np.sum(c <= 0)} points of C violate the condition (min c {c.min():.3g})"
    for name in ("appendix.md", "appendix.pdf", "junit.xml", "figures/sets.png"):
        assert (REPORT / name).stat().st_size > 0, name
