"""Model files: an exact round trip, and every hostile or broken file refused with one line."""

from __future__ import annotations

import copy
import os
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pcbf_verify.barrier import Alpha, NeuralBarrier
from pcbf_verify.checkpoint import FORMAT_TAG, FORMAT_VERSION, REQUIRED_KEYS, load_model, model_payload, save_model
from pcbf_verify.errors import InputError
from pcbf_verify.systems import get_system

TRAINING = {"method": "pareto", "sampling": "inside", "seed": 7, "iterations": 3, "lr": 1e-3}
HISTORY = {"l_vol": [0.5, 0.4, 0.3], "l_feas": [0.1, 0.05, 0.0]}


@pytest.fixture(scope="module")
def barrier() -> NeuralBarrier:
    torch.manual_seed(0)
    return NeuralBarrier(get_system("double_integrator"), hidden=(8, 8), activation="softplus", alpha=Alpha(gamma=0.5))


@pytest.fixture
def payload(barrier) -> dict:
    return model_payload(barrier, TRAINING, HISTORY)


def write(path: Path, obj) -> Path:
    torch.save(obj, path)
    return path


def refused(path: Path, pattern: str = "", system=None) -> str:
    """Load, expect InputError on one line naming the file, return the message."""
    with pytest.raises(InputError) as info:
        load_model(path, system=system)
    message = str(info.value)
    assert "\n" not in message and "\r" not in message, repr(message)
    assert str(path) in message
    if pattern:
        assert pattern in message, message
    return message


# --- round trip -----------------------------------------------------------------


def test_round_trip_gives_identical_outputs(tmp_path, barrier):
    path = tmp_path / "model.pt"
    save_model(path, barrier, TRAINING, HISTORY, extra={"note": "first", "counts": np.arange(3)})
    loaded = load_model(path)
    x = barrier.system.sample_box(np.random.default_rng(0), 500)
    np.testing.assert_array_equal(loaded.h(x), barrier.h(x))
    np.testing.assert_array_equal(loaded.condition(x), barrier.condition(x))
    assert loaded.barrier.activation == "softplus" and loaded.barrier.hidden == (8, 8)
    assert loaded.barrier.alpha.gamma == 0.5
    assert loaded.system.fingerprint == barrier.system.fingerprint
    assert loaded.training == TRAINING and loaded.history == HISTORY
    assert loaded.payload["note"] == "first"
    assert torch.equal(loaded.payload["counts"], torch.arange(3))
    for (w0, b0), (w1, b1) in zip(barrier.weights(), loaded.barrier.weights()):
        np.testing.assert_array_equal(w0, w1)
        np.testing.assert_array_equal(b0, b1)
    # The file holds only plain types and tensors: weights_only loading reads it.
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == FORMAT_TAG and raw["version"] == FORMAT_VERSION


def test_softplus_output_round_trips_and_old_files_read_as_plain(tmp_path, payload):
    """The output layer is part of the function: a softplus output survives save and load, and a file from before
    the key existed (no "output") is read with the plain output layer it was written with."""
    torch.manual_seed(1)
    soft = NeuralBarrier(get_system("double_integrator"), hidden=(8,), output="softplus")
    save_model(tmp_path / "soft.pt", soft, TRAINING, HISTORY)
    loaded = load_model(tmp_path / "soft.pt")
    x = soft.system.sample_box(np.random.default_rng(1), 300)
    assert loaded.barrier.output == "softplus"
    np.testing.assert_array_equal(loaded.h(x), soft.h(x))
    assert np.all(soft.network(torch.as_tensor(x)).detach().numpy() > 0)
    del payload["architecture"]["output"]
    old = load_model(write(tmp_path / "old.pt", payload))
    assert old.barrier.output == "linear"


def test_round_trip_with_system_parameters(tmp_path):
    system = get_system("pendulum_lqr", {"u_max": 2.5, "sharpness": 30.0})
    torch.manual_seed(1)
    barrier = NeuralBarrier(system, hidden=(6,), activation="silu")
    path = tmp_path / "pendulum.pt"
    save_model(path, barrier, TRAINING, HISTORY)
    loaded = load_model(path)
    assert loaded.system.params["u_max"] == 2.5
    x = system.sample_box(np.random.default_rng(1), 100)
    np.testing.assert_array_equal(loaded.condition(x), barrier.condition(x))


def test_save_is_atomic_and_overwrites(tmp_path, barrier):
    path = tmp_path / "sub" / "model.pt"
    save_model(path, barrier, TRAINING, HISTORY)
    save_model(path, barrier, TRAINING, {"l_vol": [1.0]})
    assert load_model(path).history == {"l_vol": [1.0]}
    assert [p.name for p in path.parent.iterdir()] == ["model.pt"]  # no temporary files left


# --- hostile files: never executed ---------------------------------------------------


class OsSystemBomb:
    """Unpickling this runs a shell command that creates a marker file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch '{self.marker}'",))


class OpenBomb:
    """Unpickling this opens (creates) a marker file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@pytest.mark.parametrize("bomb", [OsSystemBomb, OpenBomb])
@pytest.mark.parametrize("container", ["pickle", "torch_save", "inside_payload"])
def test_malicious_pickle_is_refused_and_not_executed(tmp_path, payload, bomb, container):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    if container == "pickle":
        with open(path, "wb") as handle:
            pickle.dump(bomb(marker), handle)
    elif container == "torch_save":
        torch.save(bomb(marker), path)
    else:
        hostile = dict(payload)
        hostile["history"] = {"l_vol": bomb(marker)}
        torch.save(hostile, path)
    assert not marker.exists()  # saving did not run it
    message = refused(path)
    assert "refused" in message or "not a readable" in message
    assert not marker.exists(), "loading a model file executed code"


def test_numpy_array_in_file_is_refused(tmp_path, payload):
    hostile = dict(payload)
    hostile["history"] = {"l_vol": np.zeros(3)}  # numpy needs a global: weights_only refuses it
    refused(write(tmp_path / "np.pt", hostile), "refused")


# --- broken files ---------------------------------------------------------------


def test_truncated_file(tmp_path, barrier):
    path = tmp_path / "model.pt"
    save_model(path, barrier, TRAINING, HISTORY)
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 100):
        broken = tmp_path / f"cut{cut}.pt"
        broken.write_bytes(data[:cut])
        refused(broken, "not a readable pcbf-verify model file")


def test_empty_file(tmp_path):
    path = tmp_path / "empty.pt"
    path.write_bytes(b"")
    refused(path, "not a readable")


def test_text_file(tmp_path):
    path = tmp_path / "notes.pt"
    path.write_text("this is not a model\nsecond line\n")
    refused(path, "not a readable")


def test_random_bytes(tmp_path):
    path = tmp_path / "noise.pt"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    refused(path, "not a readable")


def test_directory_and_missing_path(tmp_path):
    refused(tmp_path, "not a regular file")
    refused(tmp_path / "does_not_exist.pt", "no such file")


@pytest.mark.parametrize("top", [[1, 2, 3], "pcbf-verify-model", 42, None, torch.zeros(3)])
def test_non_dict_top_level(tmp_path, top):
    refused(write(tmp_path / "top.pt", top), "top level")


@pytest.mark.parametrize("tag", ["other-tool-model", None, 1])
def test_wrong_format_tag(tmp_path, payload, tag):
    payload["format"] = tag
    refused(write(tmp_path / "tag.pt", payload), "wrong format tag")


@pytest.mark.parametrize("version", [0, 2, "1", 1.0, True, None])
def test_wrong_version(tmp_path, payload, version):
    payload["version"] = version
    refused(write(tmp_path / "version.pt", payload), "unsupported format version")


@pytest.mark.parametrize("key", [k for k in REQUIRED_KEYS if k not in ("format", "version")])
def test_each_missing_key(tmp_path, payload, key):
    del payload[key]
    refused(write(tmp_path / f"no_{key}.pt", payload), key)


@pytest.mark.parametrize("key", ["format", "version"])
def test_missing_tag_or_version(tmp_path, payload, key):
    del payload[key]
    refused(write(tmp_path / f"no_{key}.pt", payload), "format" if key == "format" else "version")


@pytest.mark.parametrize("key", ["ref", "fingerprint"])
def test_missing_system_entry(tmp_path, payload, key):
    del payload["system"][key]
    refused(write(tmp_path / f"no_{key}.pt", payload), "system")


def test_missing_layer_and_unexpected_layer(tmp_path, payload):
    broken = copy.deepcopy(payload)
    del broken["state_dict"]["layers.1.bias"]
    refused(write(tmp_path / "lost.pt", broken), "state_dict keys disagree")
    broken = copy.deepcopy(payload)
    broken["state_dict"]["layers.3.weight"] = torch.zeros(1, 1, dtype=torch.float64)
    refused(write(tmp_path / "extra.pt", broken), "state_dict keys disagree")


@pytest.mark.parametrize(
    "key, tensor",
    [
        ("layers.0.weight", torch.zeros(2, 8, dtype=torch.float64)),  # transposed
        ("layers.1.weight", torch.zeros(8, 9, dtype=torch.float64)),
        ("layers.2.bias", torch.zeros(2, dtype=torch.float64)),
        ("layers.0.bias", torch.zeros(8, 1, dtype=torch.float64)),
    ],
)
def test_mismatched_shapes(tmp_path, payload, key, tensor):
    payload["state_dict"][key] = tensor
    refused(write(tmp_path / "shape.pt", payload), "has shape")


def test_hidden_disagrees_with_state_dict(tmp_path, payload):
    payload["architecture"]["hidden"] = [8, 16]
    refused(write(tmp_path / "hidden.pt", payload), "has shape")


@pytest.mark.parametrize("hidden", [[], [0], [-3], [8.0, 8], [True, 8], "8,8", [4096] * 65, [10**9]])
def test_bad_hidden(tmp_path, payload, hidden):
    payload["architecture"]["hidden"] = hidden
    refused(write(tmp_path / "hidden.pt", payload), "architecture.hidden")


def test_huge_claimed_layers_are_refused_before_allocation(tmp_path, payload):
    # 64 layers of 4096 would need ~8 GB; the small state_dict must be refused first.
    payload["architecture"]["hidden"] = [4096] * 64
    refused(write(tmp_path / "huge.pt", payload), "state_dict keys disagree")


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize("key", ["layers.0.weight", "layers.2.bias"])
def test_non_finite_weights(tmp_path, payload, key, value):
    tensor = payload["state_dict"][key].clone()
    tensor.view(-1)[0] = value
    payload["state_dict"][key] = tensor
    refused(write(tmp_path / "nan.pt", payload), "non-finite")


def test_integer_weights_refused(tmp_path, payload):
    payload["state_dict"]["layers.0.bias"] = torch.zeros(8, dtype=torch.int64)
    refused(write(tmp_path / "int.pt", payload), "non-float")


def test_non_tensor_weights_refused(tmp_path, payload):
    payload["state_dict"]["layers.0.bias"] = [0.0] * 8
    refused(write(tmp_path / "list.pt", payload), "not a tensor")


@pytest.mark.parametrize(
    "section, key, value, pattern",
    [
        ("architecture", "activation", "relu", "architecture.activation"),
        ("architecture", "output", "relu", "architecture.output"),
        ("architecture", "output", 1, "architecture.output"),
        ("architecture", "output", None, "architecture.output"),
        ("architecture", "periodic", [True, False], "periodic"),
        ("architecture", "in_features", 3, "in_features"),
        ("normalization", "center", [0.0], "normalization.center"),
        ("normalization", "center", [0.0, float("nan")], "non-finite"),
        ("normalization", "scale", [6.0, 0.0], "positive"),
        ("normalization", "scale", "6,6", "normalization.scale"),
        ("alpha", "gamma", -1.0, "alpha"),
        ("alpha", "gamma", "fast", "alpha"),
        ("alpha", "kind", "cubic", "alpha"),
    ],
)
def test_bad_architecture_normalization_alpha(tmp_path, payload, section, key, value, pattern):
    payload[section][key] = value
    refused(write(tmp_path / "bad.pt", payload), pattern)


@pytest.mark.parametrize("section", ["architecture", "normalization", "alpha", "state_dict", "training", "history"])
def test_sections_must_be_dicts(tmp_path, payload, section):
    payload[section] = [1, 2]
    refused(write(tmp_path / "section.pt", payload), "must be")


def test_unknown_system(tmp_path, payload):
    payload["system"]["ref"] = "no_such_system"
    refused(write(tmp_path / "unknown.pt", payload), "unknown system 'no_such_system'")


def test_bad_system_params(tmp_path, payload):
    payload["system"]["params"] = {"sharpness": 20.0, "bogus": 1}
    refused(write(tmp_path / "params.pt", payload), "bad parameters")
    payload["system"]["params"] = [20.0]
    refused(write(tmp_path / "params2.pt", payload), "params")


def test_fingerprint_mismatch_after_editing_params(tmp_path, payload):
    payload["system"]["params"]["sharpness"] = 21.0  # a different h: the model no longer fits it
    refused(write(tmp_path / "params.pt", payload), "fingerprint mismatch")


def test_fingerprint_mismatch_after_editing_fingerprint(tmp_path, payload):
    payload["system"]["fingerprint"] = "0" * 64
    refused(write(tmp_path / "fp.pt", payload), "fingerprint mismatch")


def test_fingerprint_mismatch_against_given_system(tmp_path, barrier):
    path = tmp_path / "model.pt"
    save_model(path, barrier, TRAINING, HISTORY)
    refused(path, "fingerprint mismatch", system=get_system("double_integrator", {"sharpness": 10.0}))
    assert load_model(path, system=get_system("double_integrator")).system.n == 2


# --- user system references: no import without trust ------------------------------


def test_os_system_reference_is_not_called(tmp_path, payload, monkeypatch):
    calls = []
    monkeypatch.setattr(os, "system", lambda *a, **k: calls.append(a) or 0)
    import importlib

    imported = []
    real_import = importlib.import_module
    monkeypatch.setattr(importlib, "import_module", lambda name, *a: imported.append(name) or real_import(name, *a))
    payload["system"]["ref"] = "os:system"
    payload["system"]["params"] = {"command": "touch pwned"}
    message = refused(write(tmp_path / "os.pt", payload), "user system 'os:system'")
    assert "--system" in message
    assert calls == [] and imported == []


def test_user_module_reference_is_not_imported_without_trust(tmp_path, payload, monkeypatch):
    marker = tmp_path / "imported"
    module_dir = tmp_path / "mods"
    module_dir.mkdir()
    (module_dir / "pcbf_evil_module.py").write_text(
        f"open({str(marker)!r}, 'w').close()\n\ndef build():\n    raise SystemExit('called')\n"
    )
    monkeypatch.syspath_prepend(str(module_dir))
    payload["system"]["ref"] = "pcbf_evil_module:build"
    path = write(tmp_path / "user.pt", payload)
    refused(path, "pass --system pcbf_evil_module:build")
    assert not marker.exists() and "pcbf_evil_module" not in sys.modules
    # Trusting a different reference does not trust this one.
    refused(path, "user system", system="examples.user_systems:damped_cart")
    assert not marker.exists()


def test_extra_cannot_overwrite_required_keys(barrier):
    with pytest.raises(ValueError, match="overwrite"):
        model_payload(barrier, TRAINING, HISTORY, extra={"state_dict": {}})
