"""Model file: save, load, validate.  Plain types and tensors only; loaded with weights_only=True.

The format is documented in docs/model-format.md.  Loading checks everything and
raises InputError with one line on anything wrong, never running code from the file.
A model file can come from anyone: every field's type is checked exactly (a bool is
not a number, a string is not a number), every tensor's dtype, layout, device and size,
and every limit is checked before the memory it would cost is spent.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import torch

from pcbf_verify.barrier import ACTIVATIONS, Alpha, Barrier, NeuralBarrier
from pcbf_verify.errors import InputError
from pcbf_verify.ops.network import OUTPUTS, feature_count
from pcbf_verify.polynomial import MAX_DEGREE, MAX_TERMS, FeatureMap, PolynomialBarrier
from pcbf_verify.systems import ControlAffineSystem, get_system
from pcbf_verify.untrusted import MAPPING_TYPES, SEQUENCE_TYPES, check_plain, fail, read_payload, show

FORMAT_TAG = "pcbf-verify-model"
FORMAT_VERSION = 1
REQUIRED_KEYS = ("format", "version", "system", "architecture", "normalization", "alpha", "state_dict", "training", "history")
SYSTEM_KEYS = ("ref", "params", "fingerprint")
ARCHITECTURE_KEYS = ("features", "periodic", "in_features", "hidden", "activation")
ARCHITECTURE_OPTIONAL = ("output",)  # absent in files written before it: the plain output layer
NORMALIZATION_KEYS = ("center", "scale")
ALPHA_KEYS = ("kind", "gamma")
# A polynomial barrier (kind "polynomial", from pcbf-train --method sos): the same format tag and version,
# its own sections instead of the network's.  A file without "kind" is neural, exactly as before.
POLYNOMIAL_REQUIRED = ("format", "version", "kind", "system", "architecture", "polynomial", "alpha", "training", "history")
POLYNOMIAL_KEYS = ("trig", "center", "scale", "exponents", "coefficients")

# Limits (docs/model-format.md, "Limits").  All are far above what pcbf-train writes.
MAX_LAYERS = 64
MAX_WIDTH = 4096
MAX_PARAMETERS = 10_000_000  # weights and biases of the network together
WEIGHT_DTYPES = (torch.float64, torch.float32)  # float32 widens to float64 exactly; nothing narrower
_HEX64 = re.compile(r"[0-9a-f]{64}")
_REFERENCE = re.compile(r"[A-Za-z_][A-Za-z0-9_.]*(:[A-Za-z_][A-Za-z0-9_]*)?")


def _plain(value: Any) -> Any:
    """Convert numpy scalars/arrays and tuples into types weights_only loading accepts."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return torch.as_tensor(value.copy())
    if isinstance(value, np.generic):
        return value.item()
    return value


def _with_extra(payload: dict, extra: dict | None, required) -> dict:
    """The payload with the caller's extra keys (plain types) added; none may replace a required key."""
    for key, value in (extra or {}).items():
        if key in required:
            raise ValueError(f"extra key {key!r} would overwrite a required model file key")
        payload[key] = _plain(value)
    return payload


def model_payload(barrier: NeuralBarrier, training: dict, history: dict, extra: dict | None = None) -> dict:
    system = barrier.system
    payload = {
        "format": FORMAT_TAG,
        "version": FORMAT_VERSION,
        "system": {"ref": system.reference, "params": _plain(system.params), "fingerprint": system.fingerprint},
        "architecture": {
            "features": barrier.feature_names(),
            "periodic": list(barrier.periodic),
            "in_features": barrier.in_features,
            "hidden": list(barrier.hidden),
            "activation": barrier.activation,
            "output": barrier.output,
        },
        "normalization": {"center": barrier.center.tolist(), "scale": barrier.scale.tolist()},
        "alpha": barrier.alpha.to_dict(),
        "state_dict": {k: v.detach().to(torch.float64).clone() for k, v in barrier.mlp.state_dict().items()},
        "training": _plain(training),
        "history": _plain(history),
    }
    return _with_extra(payload, extra, REQUIRED_KEYS)


def nearest_writable_folder(path: Path, what: str) -> Path | None:
    """The nearest existing folder above ``path`` (None: none exists), or InputError (one line) when it is not a
    folder or not writable: missing folders are created when ``what`` (e.g. "the report folder") is written."""
    parent = Path(path).absolute().parent
    existing = next((a for a in [parent, *parent.parents] if a.exists()), None)
    if existing is not None and not existing.is_dir():
        raise InputError(f"{existing}: is not a folder, so {what} cannot be written")
    if existing is not None and not os.access(existing, os.W_OK):
        raise InputError(f"{existing}: no permission to write {what} there")
    return existing


def atomic_write_bytes(path: Path, writer) -> None:
    """Write through a temporary file in the same folder, then rename: never a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            writer(handle)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """``atomic_write_bytes`` of ``text`` in UTF-8."""
    atomic_write_bytes(path, lambda handle: handle.write(text.encode("utf-8")))


def polynomial_payload(barrier: PolynomialBarrier, training: dict, history: dict, extra: dict | None = None) -> dict:
    system = barrier.system
    fmap = barrier.fmap
    payload = {
        "format": FORMAT_TAG,
        "version": FORMAT_VERSION,
        "kind": "polynomial",
        "system": {"ref": system.reference, "params": _plain(system.params), "fingerprint": system.fingerprint},
        "architecture": barrier.architecture(),
        "polynomial": {"trig": list(fmap.trig), "center": list(fmap.center), "scale": list(fmap.scale),
                       "exponents": torch.as_tensor(barrier.exponents.copy(), dtype=torch.int64),
                       "coefficients": torch.as_tensor(barrier.coefficients.copy(), dtype=torch.float64)},
        "alpha": barrier.alpha.to_dict(),
        "training": _plain(training),
        "history": _plain(history),
    }
    return _with_extra(payload, extra, POLYNOMIAL_REQUIRED)


def save_model(path, barrier: Barrier, training: dict, history: dict, extra: dict | None = None) -> None:
    """Write a neural or a polynomial barrier's model file (atomically).

    A network the loader would refuse (non-finite weights: training diverged; more layers or
    parameters than the limits) is not written: InputError with one line, and any earlier file stays.
    """
    if barrier.kind == "polynomial":
        payload = polynomial_payload(barrier, training, history, extra)
        if not bool(torch.isfinite(payload["polynomial"]["coefficients"]).all()):
            raise InputError(f"{path}: not written: the polynomial's coefficients are not finite")
    else:
        payload = model_payload(barrier, training, history, extra)
        hidden, state = payload["architecture"]["hidden"], payload["state_dict"]
        parameters = sum(t.numel() for t in state.values())
        if len(hidden) > MAX_LAYERS or max(hidden, default=0) > MAX_WIDTH or parameters > MAX_PARAMETERS:
            raise InputError(f"{path}: not written: a network of {len(hidden)} hidden layers (widest {max(hidden)}) and "
                             f"{parameters} parameters exceeds the model file's limits ({MAX_LAYERS} layers of at most "
                             f"{MAX_WIDTH}, {MAX_PARAMETERS} parameters)")
        bad = next((k for k, t in state.items() if not bool(torch.isfinite(t).all())), None)
        if bad is not None:
            raise InputError(f"{path}: not written: the network's weights ({bad}) are not finite: training diverged "
                             "(try a smaller --lr, or check that f, g and h are finite and scaled alike on X)")
    atomic_write_bytes(Path(path), lambda handle: torch.save(payload, handle))


class LoadedModel:
    """A validated model: the system, the barrier, and numpy-batched h(x) and condition(x)."""

    def __init__(self, path: Path, payload: dict, system: ControlAffineSystem, barrier: Barrier):
        self.path = path
        self.payload = payload
        self.system = system
        self.barrier = barrier

    def h(self, x):
        return self.barrier.h(x)

    def condition(self, x):
        return self.barrier.condition(x)

    def evaluate(self, x):
        return self.barrier.evaluate(x)

    @property
    def history(self) -> dict:
        return self.payload.get("history", {})

    @property
    def training(self) -> dict:
        return self.payload.get("training", {})


def _section(path, payload, name: str, keys: tuple[str, ...], optional: tuple[str, ...] = ()) -> dict:
    """payload[name] is a dict with exactly ``keys``, and any of ``optional``."""
    section = payload[name]
    if type(section) not in MAPPING_TYPES:
        fail(path, f"{name} must be a dict, not {show(section)}")
    missing = [k for k in keys if k not in section]
    if missing:
        fail(path, f"{name} is missing {', '.join(missing)} (it holds {', '.join(keys)})")
    unknown = sorted((k for k in section if k not in keys + optional), key=str)
    if unknown:
        shown = ", ".join(show(k) for k in unknown[:3]) + (", ..." if len(unknown) > 3 else "")
        fail(path, f"{name} has unknown key(s) {shown} (format version {FORMAT_VERSION} defines "
              f"{', '.join(keys + optional)})")
    return section


def _number(value) -> float | None:
    """The value of an int or float (not a bool, not a string), or None; may be non-finite."""
    if type(value) is float:
        return value
    if type(value) is int:  # within 64 bits (checked by _check_plain): float() cannot overflow
        return float(value)
    return None


def _numbers(path, value, length: int, what: str) -> list[float]:
    if type(value) is not list or len(value) != length:
        fail(path, f"{what} must be a list of {length} numbers, not {show(value)}")
    numbers = [_number(v) for v in value]
    bad = [v for v, x in zip(value, numbers) if x is None]
    if bad:
        fail(path, f"{what} must be a list of {length} numbers (int or float), not holding {show(bad[0])}")
    if not all(math.isfinite(v) for v in numbers):
        fail(path, f"{what} has non-finite entries")
    return numbers


def _system(path, payload, system: ControlAffineSystem | str | None) -> ControlAffineSystem:
    if type(payload["system"]) not in MAPPING_TYPES:
        fail(path, "system must be a dict holding 'ref' (str), 'params' (dict) and 'fingerprint' (str)")
    sysinfo = _section(path, payload, "system", SYSTEM_KEYS)
    ref, params, fingerprint = sysinfo["ref"], sysinfo["params"], sysinfo["fingerprint"]
    if type(ref) is not str or len(ref) > 200 or not _REFERENCE.fullmatch(ref):
        fail(path, f"system.ref must be a catalog name or package.module:function, not {show(ref)}")
    if type(params) not in MAPPING_TYPES:
        fail(path, f"system.params must be a dict of keyword arguments, not {show(params)}")
    if type(fingerprint) is not str or not _HEX64.fullmatch(fingerprint):
        fail(path, f"system.fingerprint must be 64 lowercase hex digits, not {show(fingerprint)}")
    if isinstance(system, ControlAffineSystem):
        built = system
    else:
        # A user system means importing a module: only when the caller names it too.
        if ":" in ref and system != ref:
            fail(path, f"model refers to user system '{ref}'; pass --system {ref} to trust and import it")
        try:
            built = get_system(ref, dict(params))
        except InputError as exc:
            fail(path, str(exc))
    try:
        built_fingerprint = built.fingerprint
    except Exception as exc:  # noqa: BLE001 - a user system that cannot even be hashed
        fail(path, f"system '{ref}' cannot be fingerprinted ({type(exc).__name__})")
    if built_fingerprint != fingerprint:
        fail(path, f"system '{ref}' has changed since the model was trained (fingerprint mismatch)")
    # The parameters as the system records them, types included: a file that says "20" or True
    # where the system took 20.0 built the same system only by the function's leniency.
    recorded = _plain(dict(built.params))
    for key in sorted(set(params) | set(recorded)):
        if key not in params:
            fail(path, f"system.params lacks {key!r}, which the system records as {show(recorded[key])}")
        if key not in recorded or not _same(params[key], recorded[key]):
            expected = show(recorded[key]) if key in recorded else "nothing"
            fail(path, f"system.params[{show(key)}] is {show(params[key])}; the system records {expected}")
    return built


def _same(a, b) -> bool:
    """Equal values of exactly the same types, containers compared item by item (NaN equals NaN)."""
    if type(a) is not type(b):
        return False
    if type(a) in MAPPING_TYPES:
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if type(a) in SEQUENCE_TYPES:
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if type(a) is float:
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, torch.Tensor):
        return a.dtype == b.dtype and a.shape == b.shape and bool(torch.equal(a, b))
    return a == b


def _architecture(path, payload, built: ControlAffineSystem):
    arch = _section(path, payload, "architecture", ARCHITECTURE_KEYS, ARCHITECTURE_OPTIONAL)
    hidden = arch["hidden"]
    if (
        type(hidden) is not list
        or not 0 < len(hidden) <= MAX_LAYERS
        or not all(type(w) is int and 0 < w <= MAX_WIDTH for w in hidden)
    ):
        fail(path, f"architecture.hidden must be a list of 1..{MAX_LAYERS} layer widths (each an int 1..{MAX_WIDTH}), "
              f"not {show(hidden)}")
    activation = arch["activation"]
    if type(activation) is not str or activation not in ACTIVATIONS:
        fail(path, f"architecture.activation must be one of {sorted(ACTIVATIONS)}, not {show(activation)}")
    periodic = arch["periodic"]
    if type(periodic) is not list or len(periodic) != built.n or not all(type(p) is bool for p in periodic):
        fail(path, f"architecture.periodic must be a list of {built.n} booleans (true/false), not {show(periodic)}")
    if periodic != [bool(p) for p in built.periodic]:
        fail(path, "architecture.periodic disagrees with the system")
    in_features = feature_count(built.periodic)
    if type(arch["in_features"]) is not int or arch["in_features"] != in_features:
        fail(path, f"architecture.in_features is {show(arch['in_features'])}, the system's features need {in_features}")
    features = arch["features"]
    if type(features) is not list or len(features) != in_features or not all(type(f) is str for f in features):
        fail(path, f"architecture.features must be a list of {in_features} strings, not {show(features)}")
    # "output" came later: a file without it has the plain output layer it was written with.
    output = arch.get("output", "linear")
    if type(output) is not str or output not in OUTPUTS:
        fail(path, f"architecture.output must be one of {list(OUTPUTS)}, not {show(output)}")
    return hidden, activation, output, in_features, features


def _normalization(path, payload, built: ControlAffineSystem) -> tuple[list[float], list[float]]:
    norm = _section(path, payload, "normalization", NORMALIZATION_KEYS)
    center = _numbers(path, norm["center"], built.n, "normalization.center")
    scale = _numbers(path, norm["scale"], built.n, "normalization.scale")
    if any(s <= 0 for s in scale):
        fail(path, "normalization.scale must be positive")
    # They are the state box's midpoint and half-width (up to rounding): anything else is not
    # the function the format defines, and an extreme scale would overflow the features.
    for i, (c, s, lo, hi) in enumerate(zip(center, scale, built.lo, built.hi)):
        mid, half = (float(hi) + float(lo)) / 2, (float(hi) - float(lo)) / 2
        tol = 1e-9 * max(half, abs(mid), 1e-300)
        if abs(c - mid) > tol or abs(s - half) > tol:
            fail(path, f"normalization of state {i} is center {c!r}, scale {s!r}; the system's box needs "
                  f"{mid!r}, {half!r} (its midpoint and half-width)")
    return center, scale


def _alpha(path, payload) -> Alpha:
    alpha = _section(path, payload, "alpha", ALPHA_KEYS)
    if type(alpha["kind"]) is not str or alpha["kind"] != "linear":
        fail(path, f"alpha.kind must be 'linear' (the only kind in version {FORMAT_VERSION}), not {show(alpha['kind'])}")
    gamma = _number(alpha["gamma"])
    if gamma is None:
        fail(path, f"alpha.gamma must be a number (float), not {show(alpha['gamma'])}")
    if not (math.isfinite(gamma) and gamma > 0):
        fail(path, f"alpha.gamma must be finite and > 0, not {gamma!r}")
    try:
        return Alpha(gamma=gamma, kind="linear")
    except (TypeError, ValueError) as exc:
        fail(path, f"alpha: {exc}")


def _state_dict(path, payload, hidden: list[int], in_features: int) -> dict[str, torch.Tensor]:
    state = payload["state_dict"]
    if type(state) not in MAPPING_TYPES:
        fail(path, f"state_dict must be a dict of tensors, not {show(state)}")
    # Keys and shapes are checked against the architecture before any network is allocated, so a
    # file that claims huge layers it does not contain is refused without using the memory.
    sizes = [in_features, *hidden, 1]
    expected = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        expected[f"layers.{i}.weight"] = (b, a)
        expected[f"layers.{i}.bias"] = (b,)
    if set(state) != set(expected):
        extra = sorted(show(k) for k in set(state) - set(expected))
        lost = sorted(set(expected) - set(state))
        fail(path, f"state_dict keys disagree with the architecture (missing {lost[:3]}, unexpected {extra[:3]})")
    parameters = sum(math.prod(shape) for shape in expected.values())
    if parameters > MAX_PARAMETERS:
        fail(path, f"the architecture has {parameters} parameters (at most {MAX_PARAMETERS})")
    for key, shape in expected.items():
        tensor = state[key]
        if not isinstance(tensor, torch.Tensor):
            fail(path, f"state_dict[{key!r}] is not a tensor but {show(tensor)}")
        if tuple(tensor.shape) != shape:
            fail(path, f"state_dict[{key!r}] has shape {tuple(tensor.shape)}, architecture needs {shape}")
        if not tensor.is_floating_point():
            fail(path, f"state_dict[{key!r}] has non-float dtype {str(tensor.dtype).replace('torch.', '')} "
                  "(weights are float64 or float32)")
        if tensor.dtype not in WEIGHT_DTYPES:
            fail(path, f"state_dict[{key!r}] has dtype {str(tensor.dtype).replace('torch.', '')}; weights are float64 "
                  "or float32 (a narrower type is refused, not converted)")
        if not bool(torch.isfinite(tensor).all()):
            fail(path, f"state_dict[{key!r}] has non-finite weights")
    return {k: state[k].detach().to(torch.float64) for k in expected}


def validate_payload(path, payload: dict, system: ControlAffineSystem | str | None = None) -> LoadedModel:
    if type(payload) not in MAPPING_TYPES:
        fail(path, f"not a pcbf-verify model file (top level is {type(payload).__name__}, expected a dict)")
    tag = payload.get("format")
    if type(tag) is not str or tag != FORMAT_TAG:
        fail(path, f"wrong format tag {show(tag)} (expected {FORMAT_TAG!r})")
    version = payload.get("version")
    if type(version) is not int or version != FORMAT_VERSION:  # True == 1 and 1.0 == 1 are not versions
        fail(path, f"unsupported format version {show(version)} (this pcbf-verify reads version {FORMAT_VERSION})")
    check_plain(path, payload)
    kind = payload.get("kind", "neural")
    if type(kind) is not str or kind not in ("neural", "polynomial"):
        fail(path, f"kind must be 'neural' or 'polynomial', not {show(kind)}")
    if kind == "polynomial":
        return _polynomial_model(path, payload, system)
    _check_keys(path, payload, REQUIRED_KEYS)
    built = _system(path, payload, system)
    hidden, activation, output, in_features, features = _architecture(path, payload, built)
    center, scale = _normalization(path, payload, built)
    alpha_obj = _alpha(path, payload)
    weights = _state_dict(path, payload, hidden, in_features)
    try:
        barrier = NeuralBarrier(built, hidden=tuple(hidden), activation=activation, alpha=alpha_obj, output=output)
        barrier.mlp.load_state_dict(weights)
        barrier.center.copy_(torch.tensor(center, dtype=torch.float64))
        barrier.scale.copy_(torch.tensor(scale, dtype=torch.float64))
    except (RuntimeError, ValueError) as exc:  # e.g. a user system whose boxes the barrier refuses
        fail(path, f"cannot build the barrier ({type(exc).__name__}: {str(exc)[:160]})")
    if features != barrier.feature_names():  # the names the system gives its features, not free text
        fail(path, f"architecture.features must be the system's feature names {barrier.feature_names()}, "
              f"not {[f[:40] for f in features]}")
    barrier.eval()
    return LoadedModel(Path(path), payload, built, barrier)


def _tensor(path, value, dtype: torch.dtype, ndim: int, what: str) -> torch.Tensor:
    if not isinstance(value, torch.Tensor) or value.dtype != dtype or value.dim() != ndim:
        fail(path, f"{what} must be a {str(dtype).replace('torch.', '')} tensor of {ndim} dimension(s), not {show(value)}")
    return value


def _polynomial_section(path, payload, built: ControlAffineSystem) -> tuple[FeatureMap, torch.Tensor, torch.Tensor]:
    poly = _section(path, payload, "polynomial", POLYNOMIAL_KEYS)
    trig = poly["trig"]
    if type(trig) is not list or len(trig) != built.n or not all(type(t) is bool for t in trig):
        fail(path, f"polynomial.trig must be a list of {built.n} booleans (true/false), not {show(trig)}")
    center = _numbers(path, poly["center"], built.n, "polynomial.center")
    scale = _numbers(path, poly["scale"], built.n, "polynomial.scale")
    fmap = FeatureMap.for_system(built, trig)
    # The state box's midpoint and half-width exactly as pcbf-train computes them: any other is not the format's function.
    if tuple(center) != fmap.center or tuple(scale) != fmap.scale:
        fail(path, "polynomial.center and polynomial.scale must be the state box's midpoint and half-width")
    exponents = _tensor(path, poly["exponents"], torch.int64, 2, "polynomial.exponents")
    coefficients = _tensor(path, poly["coefficients"], torch.float64, 1, "polynomial.coefficients")
    terms = exponents.shape[0]
    if not 0 < terms <= MAX_TERMS or exponents.shape[1] != fmap.count or coefficients.shape[0] != terms:
        fail(path, f"polynomial.exponents must be (terms, {fmap.count}) and coefficients (terms,), 1 <= terms <= "
              f"{MAX_TERMS}; got {tuple(exponents.shape)} and {tuple(coefficients.shape)}")
    if bool((exponents < 0).any()) or int(exponents.sum(dim=1).max()) > MAX_DEGREE:
        fail(path, f"polynomial.exponents must be >= 0 with total degree <= {MAX_DEGREE} per term")
    if torch.unique(exponents, dim=0).shape[0] != terms:
        fail(path, "polynomial.exponents repeat a monomial")
    if not bool(torch.isfinite(coefficients).all()):
        fail(path, "polynomial.coefficients has non-finite entries")
    return fmap, exponents, coefficients


def _check_keys(path, payload: dict, required) -> None:
    """Every required key present, and the training and history sections dicts (either kind of model file)."""
    missing = [k for k in required if k not in payload]
    if missing:
        fail(path, f"missing keys: {', '.join(missing)}")
    for name in ("training", "history"):
        if type(payload[name]) not in MAPPING_TYPES:
            fail(path, f"training and history must be dicts ({name} is {show(payload[name])})")


def _polynomial_model(path, payload: dict, system) -> LoadedModel:
    _check_keys(path, payload, POLYNOMIAL_REQUIRED)
    built = _system(path, payload, system)
    fmap, exponents, coefficients = _polynomial_section(path, payload, built)
    alpha_obj = _alpha(path, payload)
    try:
        barrier = PolynomialBarrier(built, fmap, exponents.numpy().copy(), coefficients.numpy().copy(), alpha_obj)
    except (RuntimeError, ValueError) as exc:
        fail(path, f"cannot build the barrier ({type(exc).__name__}: {str(exc)[:160]})")
    arch = payload["architecture"]
    if type(arch) not in MAPPING_TYPES or not _same(dict(arch), _plain(barrier.architecture())):
        fail(path, f"architecture must describe the polynomial ({barrier.architecture()}), not {show(arch)}")
    return LoadedModel(Path(path), payload, built, barrier)


def load_model(path, system: ControlAffineSystem | str | None = None) -> LoadedModel:
    """Load and validate a model file.  ``system`` trusts a user system (object or its reference)."""
    path = Path(path)
    return validate_payload(path, read_payload(path), system)
