"""Model file: save, load, validate.  Plain types and tensors only; loaded with weights_only=True.

The format is documented in docs/model-format.md.  Loading checks everything and
raises InputError with one line on anything wrong, never running code from the file.
"""

from __future__ import annotations

import math
import os
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any

import torch

from pcbf_verify.barrier import ACTIVATIONS, Alpha, NeuralBarrier
from pcbf_verify.errors import InputError
from pcbf_verify.systems import ControlAffineSystem, get_system

FORMAT_TAG = "pcbf-verify-model"
FORMAT_VERSION = 1
REQUIRED_KEYS = ("format", "version", "system", "architecture", "normalization", "alpha", "state_dict", "training", "history")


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
        },
        "normalization": {"center": barrier.center.tolist(), "scale": barrier.scale.tolist()},
        "alpha": barrier.alpha.to_dict(),
        "state_dict": {k: v.detach().to(torch.float64).clone() for k, v in barrier.mlp.state_dict().items()},
        "training": _plain(training),
        "history": _plain(history),
    }
    for key, value in (extra or {}).items():
        if key in REQUIRED_KEYS:
            raise ValueError(f"extra key {key!r} would overwrite a required model file key")
        payload[key] = _plain(value)
    return payload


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


def save_model(path, barrier: NeuralBarrier, training: dict, history: dict, extra: dict | None = None) -> None:
    payload = model_payload(barrier, training, history, extra)
    atomic_write_bytes(Path(path), lambda handle: torch.save(payload, handle))


class LoadedModel:
    """A validated model: the system, the barrier, and numpy-batched h(x) and condition(x)."""

    def __init__(self, path: Path, payload: dict, system: ControlAffineSystem, barrier: NeuralBarrier):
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


def _fail(path, message: str):
    # One line, always: a message built from a library's exception may span several.
    raise InputError(" ".join(f"{path}: {message}".split()))


def _read(path: Path) -> dict:
    if not path.exists():
        _fail(path, "no such file")
    if not path.is_file():
        _fail(path, "not a regular file")
    if path.stat().st_size == 0:
        _fail(path, "not a readable pcbf-verify model file (the file is empty)")
    try:
        with warnings.catch_warnings():
            # torch warns about foreign pickle protocols; the refusal below says what matters.
            warnings.simplefilter("ignore")
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, foreign pickle, refused global: all one line
        text = str(exc)
        first = text.strip().splitlines()[0] if text.strip() else ""
        reason = f"{type(exc).__name__}: {first[:160]}" if first else type(exc).__name__
        if "weights_only" in text or "Unsupported global" in text or "GLOBAL" in text:
            reason = "the file contains Python objects other than tensors and plain types (refused, not executed)"
        elif "central directory" in text or "PytorchStreamReader" in text:
            reason = "truncated or corrupt archive"
        elif not zipfile.is_zipfile(path):
            reason = f"not a torch archive; {reason}"
        _fail(path, f"not a readable pcbf-verify model file ({reason})")
    if not isinstance(payload, dict):
        _fail(path, f"not a pcbf-verify model file (top level is {type(payload).__name__}, expected a dict)")
    return payload


def _check_list_of_numbers(path, value, length, what):
    if not isinstance(value, list) or len(value) != length or not all(isinstance(v, (int, float)) for v in value):
        _fail(path, f"{what} must be a list of {length} numbers")
    if not all(math.isfinite(v) for v in value):
        _fail(path, f"{what} has non-finite entries")


def validate_payload(path, payload: dict, system: ControlAffineSystem | str | None = None) -> LoadedModel:
    if payload.get("format") != FORMAT_TAG:
        _fail(path, f"wrong format tag {payload.get('format')!r} (expected {FORMAT_TAG!r})")
    version = payload.get("version")
    if type(version) is not int or version != FORMAT_VERSION:  # True == 1 and 1.0 == 1 are not versions
        _fail(path, f"unsupported format version {version!r} (this pcbf-verify reads version {FORMAT_VERSION})")
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        _fail(path, f"missing keys: {', '.join(missing)}")
    sysinfo = payload["system"]
    if not isinstance(sysinfo, dict) or not isinstance(sysinfo.get("ref"), str) or not isinstance(sysinfo.get("params", {}), dict):
        _fail(path, "system must hold 'ref' (str), 'params' (dict) and 'fingerprint' (str)")
    ref = sysinfo["ref"]
    if not isinstance(sysinfo.get("fingerprint"), str):
        _fail(path, "system fingerprint missing")
    if isinstance(system, ControlAffineSystem):
        built = system
    else:
        # A user system means importing a module: only when the caller names it too.
        if ":" in ref and system != ref:
            _fail(path, f"model refers to user system '{ref}'; pass --system {ref} to trust and import it")
        try:
            built = get_system(ref, sysinfo.get("params", {}))
        except InputError as exc:
            _fail(path, str(exc))
    if built.fingerprint != sysinfo["fingerprint"]:
        _fail(path, f"system '{ref}' has changed since the model was trained (fingerprint mismatch)")
    arch = payload["architecture"]
    if not isinstance(arch, dict):
        _fail(path, "architecture must be a dict")
    hidden = arch.get("hidden")
    if (
        not isinstance(hidden, list)
        or not 0 < len(hidden) <= 64
        or not all(type(w) is int and 0 < w <= 4096 for w in hidden)
    ):
        _fail(path, "architecture.hidden must be a list of 1..64 layer widths (each 1..4096)")
    if arch.get("activation") not in ACTIVATIONS:
        _fail(path, f"architecture.activation must be one of {sorted(ACTIVATIONS)}")
    periodic = arch.get("periodic", [False] * built.n)
    if periodic != [bool(p) for p in built.periodic]:
        _fail(path, "architecture.periodic disagrees with the system")
    norm = payload["normalization"]
    if not isinstance(norm, dict):
        _fail(path, "normalization must be a dict")
    _check_list_of_numbers(path, norm.get("center"), built.n, "normalization.center")
    _check_list_of_numbers(path, norm.get("scale"), built.n, "normalization.scale")
    if any(s <= 0 for s in norm["scale"]):
        _fail(path, "normalization.scale must be positive")
    alpha = payload["alpha"]
    if not isinstance(alpha, dict):
        _fail(path, "alpha must be a dict")
    try:
        alpha_obj = Alpha(gamma=float(alpha.get("gamma", float("nan"))), kind=alpha.get("kind", "linear"))
    except (TypeError, ValueError) as exc:
        _fail(path, f"alpha: {exc}")
    state = payload["state_dict"]
    if not isinstance(state, dict):
        _fail(path, "state_dict must be a dict of tensors")
    # Shapes are checked against the architecture before any network is allocated, so a
    # file that claims huge layers it does not contain is refused without using the memory.
    in_features = sum(2 if p else 1 for p in built.periodic)
    if arch.get("in_features", in_features) != in_features:
        _fail(path, f"architecture.in_features is {arch.get('in_features')!r}, the system's features need {in_features}")
    sizes = [in_features, *hidden, 1]
    expected = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        expected[f"layers.{i}.weight"] = (b, a)
        expected[f"layers.{i}.bias"] = (b,)
    if set(state) != set(expected):
        extra = sorted(map(str, set(state) - set(expected)))
        lost = sorted(set(expected) - set(state))
        _fail(path, f"state_dict keys disagree with the architecture (missing {lost[:3]}, unexpected {extra[:3]})")
    for key, shape in expected.items():
        tensor = state[key]
        if not isinstance(tensor, torch.Tensor):
            _fail(path, f"state_dict[{key!r}] is not a tensor")
        if tuple(tensor.shape) != shape:
            _fail(path, f"state_dict[{key!r}] has shape {tuple(tensor.shape)}, architecture needs {shape}")
        if not tensor.is_floating_point() or not torch.isfinite(tensor).all():
            _fail(path, f"state_dict[{key!r}] has non-finite or non-float weights")
    barrier = NeuralBarrier(built, hidden=tuple(hidden), activation=arch["activation"], alpha=alpha_obj)
    barrier.mlp.load_state_dict({k: v.to(torch.float64) for k, v in state.items()})
    barrier.center.copy_(torch.tensor(norm["center"], dtype=torch.float64))
    barrier.scale.copy_(torch.tensor(norm["scale"], dtype=torch.float64))
    if not isinstance(payload["training"], dict) or not isinstance(payload["history"], dict):
        _fail(path, "training and history must be dicts")
    barrier.eval()
    return LoadedModel(Path(path), payload, built, barrier)


def load_model(path, system: ControlAffineSystem | str | None = None) -> LoadedModel:
    """Load and validate a model file.  ``system`` trusts a user system (object or its reference)."""
    path = Path(path)
    return validate_payload(path, _read(path), system)
