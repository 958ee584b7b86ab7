"""The polynomial barrier kind (pcbf_verify/polynomial.py): its forms against an independent evaluation of the
stored monomials, the polynomial form of system expressions, and the model file (round trip, hostile files)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch

from pcbf_verify.checkpoint import load_model, save_model, validate_payload
from pcbf_verify.errors import InputError
from pcbf_verify.polynomial import FeatureMap, NotPolynomial, PolynomialBarrier, polynomial_form, trig_states
from pcbf_verify.systems import get_system

EXPONENTS = [[0, 0, 0], [2, 0, 0], [0, 1, 0], [0, 0, 2], [1, 0, 1], [3, 1, 2]]
COEFFICIENTS = [0.7, -0.9, 0.3, -0.8, 0.25, -0.1]


@pytest.fixture(scope="module")
def pendulum():
    return get_system("inverted_pendulum")


@pytest.fixture(scope="module")
def barrier(pendulum):
    return PolynomialBarrier(pendulum, FeatureMap.for_system(pendulum, (True, False)), EXPONENTS, COEFFICIENTS)


def _direct(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """b and its gradient from the monomials by hand: z = (sin theta, cos theta, omega / 1)."""
    th, w = x[:, 0], x[:, 1]
    s, c = np.sin(th), np.cos(th)
    val, dth, dw = np.zeros(len(x)), np.zeros(len(x)), np.zeros(len(x))
    for (a, b, k), coef in zip(EXPONENTS, COEFFICIENTS):
        val += coef * s**a * c**b * w**k
        # d/dtheta s^a c^b = a s^(a-1) c^(b+1) - b s^(a+1) c^(b-1)
        dsc = (a * s ** max(a - 1, 0) * c ** (b + 1) if a else 0.0) - (b * s ** (a + 1) * c ** max(b - 1, 0) if b else 0.0)
        dth += coef * dsc * w**k
        dw += coef * s**a * c**b * (k * w ** max(k - 1, 0) if k else 0.0)
    return val, np.stack([dth, dw], axis=1)


def test_value_gradient_and_bounds_agree_with_the_monomials(barrier, pendulum):
    rng = np.random.default_rng(3)
    x = pendulum.sample_box(rng, 500)
    val, grad = barrier.value_and_grad(x)
    ref_val, ref_grad = _direct(x)
    np.testing.assert_allclose(val, ref_val, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(grad, ref_grad, rtol=1e-10, atol=1e-10)
    # Interval enclosures over random boxes hold every sampled value inside.
    lo = pendulum.sample_box(rng, 50)
    hi = lo + rng.random((50, 2)) * 0.3
    bounds = barrier.raw_bounds(lo, hi, order=1)
    for k in range(50):
        pts = lo[k] + rng.random((40, 2)) * (hi[k] - lo[k])
        ev = barrier.evaluate(pts)
        assert np.all(bounds["h_theta"].lo[k] <= ev["h_theta"]) and np.all(ev["h_theta"] <= bounds["h_theta"].hi[k])
        assert np.all(bounds["c_v"].lo[k] <= ev["c_v"]) and np.all(ev["c_v"] <= bounds["c_v"].hi[k])
    assert barrier.degree == 6 and barrier.architecture()["trig"] == [True, False]


def test_polynomial_form_of_the_catalog(pendulum):
    trig = trig_states(pendulum, [pendulum.f, pendulum.g])
    assert trig == (True, False)
    fmap = FeatureMap.for_system(pendulum, trig)
    f = polynomial_form(pendulum, pendulum.f, fmap, "f")
    assert f == [{(0, 0, 1): 1.0}, {(1, 0, 0): 1.0}]  # theta' = omega, omega' = sin(theta)
    with pytest.raises(NotPolynomial, match="theta outside sin/cos"):
        polynomial_form(pendulum, pendulum.h, fmap, "h")
    di = get_system("double_integrator")
    with pytest.raises(NotPolynomial, match="exp"):
        polynomial_form(di, di.h, FeatureMap.for_system(di, (False, False)), "h")
    x = di.x
    p = polynomial_form(di, ca.vertcat(x[0] ** 3 / 2 - 3 * x[0] * x[1]), FeatureMap.for_system(di, (False, False)), "e")
    assert p == [{(3, 0): 6.0**3 / 2, (1, 1): -3 * 36.0}]  # x = 6 z on X = [-6, 6]^2


def test_model_file_round_trip_is_exact(barrier, tmp_path):
    path = tmp_path / "poly.pt"
    save_model(path, barrier, {"method": "sos"}, {"eps": [0.1, 0.01]})
    loaded = load_model(path)
    assert loaded.barrier.kind == "polynomial"
    assert np.array_equal(loaded.barrier.exponents, barrier.exponents)
    assert loaded.barrier.coefficients.tobytes() == barrier.coefficients.tobytes()  # bit for bit
    x = barrier.system.sample_box(np.random.default_rng(0), 100)
    assert np.array_equal(loaded.barrier.h(x), barrier.h(x))


def _payload(barrier, tmp_path):
    path = tmp_path / "p.pt"
    save_model(path, barrier, {"method": "sos"}, {})
    return torch.load(path, weights_only=True)


HOSTILE = [
    ("kind", lambda p: p.update(kind="quantum"), "kind must be"),
    ("kind type", lambda p: p.update(kind=1), "kind must be"),
    ("missing section", lambda p: p.pop("polynomial"), "missing keys: polynomial"),
    ("float exponents", lambda p: p["polynomial"].update(exponents=p["polynomial"]["exponents"].double()), "int64"),
    ("float32 coefficients", lambda p: p["polynomial"].update(coefficients=p["polynomial"]["coefficients"].float()),
     "float64"),
    ("negative exponent", lambda p: p["polynomial"]["exponents"].__setitem__((1, 0), -2), ">= 0"),
    ("huge degree", lambda p: p["polynomial"]["exponents"].__setitem__((1, 0), 10**6), "total degree"),
    ("repeated monomial", lambda p: p["polynomial"]["exponents"].__setitem__(1, torch.zeros(3, dtype=torch.int64)),
     "repeat"),
    ("nan coefficient", lambda p: p["polynomial"]["coefficients"].__setitem__(0, float("nan")), "non-finite"),
    ("shape mismatch", lambda p: p["polynomial"].update(coefficients=torch.zeros(2, dtype=torch.float64)), "terms"),
    ("wrong feature count", lambda p: p["polynomial"].update(exponents=torch.zeros((6, 2), dtype=torch.int64)),
     "terms"),
    ("trig flags", lambda p: p["polynomial"].update(trig=[True]), "trig must be"),
    ("scale", lambda p: p["polynomial"].update(scale=[1.0, 2.0]), "midpoint and half-width"),
    ("unknown key", lambda p: p["polynomial"].update(extra=1), "unknown key"),
    ("architecture lies", lambda p: p["architecture"].update(degree=2), "architecture must describe"),
    ("fingerprint", lambda p: p["system"].update(fingerprint="0" * 64), "fingerprint mismatch"),
]


@pytest.mark.parametrize("name,damage,message", HOSTILE, ids=[h[0] for h in HOSTILE])
def test_hostile_polynomial_files_are_refused_in_one_line(barrier, tmp_path, name, damage, message):
    payload = _payload(barrier, tmp_path)
    damage(payload)
    with pytest.raises(InputError) as info:
        validate_payload(tmp_path / "p.pt", payload)
    text = str(info.value)
    assert message in text and "\n" not in text


def test_a_neural_file_without_kind_loads_as_before(tmp_path):
    from pcbf_verify.barrier import NeuralBarrier

    system = get_system("double_integrator")
    save_model(tmp_path / "n.pt", NeuralBarrier(system, hidden=(4,)), {}, {})
    payload = torch.load(tmp_path / "n.pt", weights_only=True)
    assert "kind" not in payload
    assert load_model(tmp_path / "n.pt").barrier.kind == "neural"


def test_the_doc_snippet_rebuilds_b(barrier, tmp_path):
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "model-format.md").read_text()
    (snippet,) = [b for b in re.findall(r"```python\n(.*?)```", doc, flags=re.S) if "def polynomial_b(" in b]
    namespace: dict = {}
    exec(compile(snippet, "model-format.md", "exec"), namespace)  # noqa: S102 - our own documentation
    save_model(tmp_path / "b.pt", barrier, {}, {})
    x = barrier.system.sample_box(np.random.default_rng(1), 300)
    got = namespace["polynomial_b"](torch.load(tmp_path / "b.pt", weights_only=True), x)
    np.testing.assert_allclose(got, barrier.h(x), rtol=1e-12, atol=1e-12)
