"""Fuzz the model-file loader and pcbf-certify with 10^4 mutated model files.

Mutants are made from valid model files (default: reports/double_integrator/model.pt and two
untrained barriers, softplus and silu, written by pcbf_verify.checkpoint.save_model), seeded and
reproducible (mutant i depends only on the seed, i and the base files):

* byte-level: bit flips, byte overwrites, truncation, insertion, deletion, corrupted zip entries
  and headers, a mutated pickle or storage record re-zipped with valid checksums, pickle opcode
  surgery (deep nesting far beyond what torch.save can write, foreign globals);
* structural: the loaded payload with keys dropped, added or renamed, values of the wrong type
  (str, bool, None, list, dict, huge or negative ints, NaN, inf, complex, bytes, sets, dtypes,
  devices), tensors of the wrong dtype (float16, bfloat16, int, bool, complex, float8), shape or
  layout (sparse, meta, quantized, nested, stride-0 views claiming 10^10 elements), changed
  fingerprints, references to unknown systems and to module paths like ``os:system``, deep,
  shared and cyclic structures; saved with torch.save.

Each mutant goes through pcbf_verify.checkpoint.load_model in a worker process (memory capped,
per-mutant alarm) and is classified: accepted, rejected (InputError, one line naming the file),
TRACEBACK (any other exception, or a message that is not one line), HANG (past the timeout) or
CRASH (the worker died).  A subset then runs through the real ``pcbf-certify MUTANT --quiet ...``
in a subprocess: its exit code must be 0, 1, 2, 3 or 5 (never 4, internal error), stderr must
hold no traceback, exactly one ``pcbf-certify: error:`` line when the exit code is 2 and nothing
otherwise (--quiet), and no temporary file or half-written report folder may be left behind.

Run:  python benchmarks/fuzz_models.py [--mutants 10000] [--cli 60] [--seed 0] [--workers 2]
Writes benchmarks/results/fuzz_models.json and .md (with --out, elsewhere).
"""

from __future__ import annotations

import collections
import copy
import io
import json
import os
import pickle
import random
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DEFAULT_MODEL = ROOT / "reports" / "double_integrator" / "model.pt"
FAILURES = ("TRACEBACK", "HANG", "CRASH")
CLI_OK_CODES = (0, 1, 2, 3, 5)
MARKER_ENV = "PCBF_FUZZ_MARKER_DIR"


class Skip(Exception):
    """This draw cannot make a mutant (e.g. torch.save refuses the object); the next draw is tried."""


# ----------------------------------------------------------------------------- base models


def make_base_models(folder: Path, model: Path | None = DEFAULT_MODEL) -> list[Path]:
    """The valid files mutants are made from: ``model`` (if it exists) and untrained softplus/silu barriers."""
    import torch

    from pcbf_verify.barrier import Alpha, NeuralBarrier
    from pcbf_verify.checkpoint import save_model
    from pcbf_verify.systems import get_system

    folder.mkdir(parents=True, exist_ok=True)
    bases = []
    if model is not None and Path(model).is_file():
        bases.append(Path(model))
    for name, system, activation, hidden in (
        ("softplus_di", "double_integrator", "softplus", (8, 8)),
        ("silu_pendulum", "inverted_pendulum", "silu", (6,)),
    ):
        torch.manual_seed(len(name))
        barrier = NeuralBarrier(get_system(system), hidden=hidden, activation=activation, alpha=Alpha(gamma=0.5))
        path = folder / f"{name}.pt"
        save_model(path, barrier, {"method": "pareto", "seed": 0, "iterations": 1}, {"loss_vol": [1.0, 0.5]},
                   extra={"hard_set": torch.zeros(4, 2, dtype=torch.float64)})
        bases.append(path)
    return bases


# ----------------------------------------------------------------------------- hostile values


class Marker:
    """Unpickled without restriction, this creates a file in the marker folder: proof that code ran."""

    def __init__(self, name: str):
        self.name = name

    def __reduce__(self):
        folder = os.environ.get(MARKER_ENV, tempfile.gettempdir())
        return (open, (os.path.join(folder, f"executed-{self.name}"), "w"))


def _tensor_values(rng: random.Random):
    import torch

    kind = rng.choice([
        "complex", "float16", "bfloat16", "int64", "int32", "bool", "uint8", "float8", "uint16", "scalar",
        "empty", "sparse", "csr", "meta", "expanded", "quantized", "nested", "parameter", "conj", "nan",
        "inf", "huge", "transposed", "requires_grad",
    ])
    base = torch.randn(3, 2, dtype=torch.float64)
    if kind == "complex":
        return kind, torch.randn(3, 2, dtype=torch.complex128)
    if kind in ("float16", "bfloat16", "int64", "int32", "bool", "uint8"):
        return kind, base.to(getattr(torch, kind))
    if kind == "float8":
        return kind, torch.zeros(3, dtype=torch.float8_e4m3fn)
    if kind == "uint16":
        return kind, torch.zeros(3, dtype=torch.uint16)
    if kind == "scalar":
        return kind, torch.tensor(1.5, dtype=torch.float64)
    if kind == "empty":
        return kind, torch.zeros(0, dtype=torch.float64)
    if kind == "sparse":
        return kind, base.to_sparse()
    if kind == "csr":
        return kind, base.to_sparse_csr()
    if kind == "meta":
        return kind, torch.zeros(3, 2, dtype=torch.float64, device="meta")
    if kind == "expanded":
        return kind, torch.zeros(1, dtype=torch.float64).expand(10**10)
    if kind == "quantized":
        return kind, torch.quantize_per_tensor(torch.rand(4), 0.1, 0, torch.quint8)
    if kind == "nested":
        return kind, torch.nested.nested_tensor([torch.rand(2, dtype=torch.float64), torch.rand(3, dtype=torch.float64)])
    if kind == "parameter":
        return kind, torch.nn.Parameter(base)
    if kind == "conj":
        return kind, torch.randn(2, dtype=torch.complex128).conj()
    if kind == "nan":
        return kind, torch.full((3, 2), float("nan"), dtype=torch.float64)
    if kind == "inf":
        return kind, torch.full((3, 2), float("inf"), dtype=torch.float64)
    if kind == "huge":
        return kind, torch.full((3, 2), 1e308, dtype=torch.float64)
    if kind == "transposed":
        return kind, torch.randn(2, 3, dtype=torch.float64).t()
    return kind, base.clone().requires_grad_(True)


def hostile_value(rng: random.Random):
    """(name, value): a value of a type or size a model file should not hold where it lands."""
    import torch

    group = rng.choice(["str", "bool", "none", "list", "dict", "int", "float", "other", "tensor", "tensor"])
    if group == "str":
        choice = rng.choice(["1.0", "", "nan", "true", "tanh\n", "\x00\u202e\U0001f600", "x" * 200_001, "-0",
                             "y" * 99_999])
        return f"str:{choice[:10]!r}", choice
    if group == "bool":
        return "bool", rng.choice([True, False])
    if group == "none":
        return "None", None
    if group == "list":
        choice = rng.choice([[], [1, 2], [None], [[[]]], ["a"] * 3, [True, False], [float("nan")]])
        return f"list:{choice!r}"[:30], choice
    if group == "dict":
        choice = rng.choice([{}, {"a": 1}, {1: "int key"}, {(1, 2): "tuple key"}, {None: 1}, {"": {"": {}}}])
        return f"dict:{choice!r}"[:30], choice
    if group == "int":
        choice = rng.choice([0, -1, 1, 2**63, 2**64, -(2**63) - 1, 2**200, -(10**5000), 10**400])
        return f"int:{choice.bit_length()}bits", choice
    if group == "float":
        choice = rng.choice([float("nan"), float("inf"), float("-inf"), -0.0, 1e308, 5e-324, -1e308])
        return f"float:{choice!r}", choice
    if group == "other":
        choice = rng.choice(["complex", "bytes", "bytearray", "set", "size", "device", "meta_device", "dtype",
                             "counter", "ordered", "tuple", "marker", "function"])
        value = {
            "complex": complex(1, 2), "bytes": b"\x00abc", "bytearray": bytearray(b"xyz"), "set": {1, 2},
            "size": torch.Size([2, 3]), "device": torch.device("cpu"), "meta_device": torch.device("meta"),
            "dtype": torch.float16, "counter": collections.Counter({"a": 1}),
            "ordered": collections.OrderedDict(a=1.0), "tuple": (1.0, 2.0), "marker": Marker(f"v{rng.random():.6f}"),
            "function": os.system,
        }[choice]
        return choice, value
    name, value = _tensor_values(rng)
    return f"tensor:{name}", value


# ----------------------------------------------------------------------------- paths into the payload


def _paths(obj, depth: int = 5, prefix: tuple = ()) -> list[tuple]:
    """Paths to nodes (dict keys, list indices; long lists only at their ends), up to ``depth`` deep."""
    out = []
    if depth == 0:
        return out
    if isinstance(obj, dict):
        for key, value in obj.items():
            out.append(prefix + (key,))
            out += _paths(value, depth - 1, prefix + (key,))
    elif isinstance(obj, list):
        indices = range(len(obj)) if len(obj) <= 4 else [0, 1, len(obj) - 1]
        for i in indices:
            out.append(prefix + (i,))
            out += _paths(obj[i], depth - 1, prefix + (i,))
    return out


def _get(obj, path):
    for key in path:
        obj = obj[key]
    return obj


def _set(obj, path, value):
    _get(obj, path[:-1])[path[-1]] = value


def _dict_paths(payload) -> list[tuple]:
    return [()] + [p for p in _paths(payload) if isinstance(_get(payload, p), dict)]


# ----------------------------------------------------------------------------- structural mutations


def _m_drop_key(rng, p):
    where = rng.choice([d for d in _dict_paths(p) if _get(p, d)])
    key = rng.choice(sorted(_get(p, where), key=str))
    del _get(p, where)[key]
    return f"drop {where + (key,)}"[:80]


def _m_add_key(rng, p):
    where = rng.choice(_dict_paths(p))
    name, value = hostile_value(rng)
    key = rng.choice(["extra", "", "layers.9.weight", "__class__", "format", "x" * 300])
    _get(p, where)[key] = value
    return f"add {where + (key[:20],)} = {name}"[:80]


def _m_nonstr_key(rng, p):
    where = rng.choice(_dict_paths(p))
    key = rng.choice([1, None, 2.5, True, (1, 2)])
    _get(p, where)[key] = 1.0
    return f"key {key!r} in {where}"[:80]


def _m_rename_key(rng, p):
    where = rng.choice([d for d in _dict_paths(p) if _get(p, d)])
    d = _get(p, where)
    key = rng.choice(sorted(d, key=str))
    new = rng.choice([key.upper(), key + " ", " " + key, key[:-1], key + "_old"]) if isinstance(key, str) else "k"
    d[new] = d.pop(key)
    return f"rename {where + (key,)} -> {new!r}"[:80]


def _m_change_type(rng, p):
    path = rng.choice(_paths(p, depth=4))
    name, value = hostile_value(rng)
    _set(p, path, value)
    return f"{path} = {name}"[:80]


def _m_section_type(rng, p):
    key = rng.choice(["system", "architecture", "normalization", "alpha", "state_dict", "training", "history",
                      "format", "version"])
    name, value = hostile_value(rng)
    p[key] = value
    return f"{key} = {name}"


def _m_gamma(rng, p):
    value = rng.choice(["1.0", True, False, 0, 0.0, -0.0, -1.0, 1, 3, 1e308, 1e-308, float("nan"), float("inf"),
                        10**30, 2**64, complex(1, 0), None, [1.0], "fast"])
    if rng.random() < 0.3:
        import torch

        value = rng.choice([torch.tensor(1.0, dtype=torch.float64), torch.tensor([1.0]), torch.tensor(True)])
    p["alpha"]["gamma"] = value
    return f"gamma = {type(value).__name__}:{value!r}"[:80]


def _m_alpha_kind(rng, p):
    value = rng.choice(["cubic", "Linear", "", None, 1, True, ["linear"]])
    p["alpha"]["kind"] = value
    return f"kind = {value!r}"


def _m_normalization(rng, p):
    key = rng.choice(["center", "scale"])
    values = p["normalization"][key]
    how = rng.choice(["element", "length", "tuple", "tensor", "scale_tiny", "scale_huge", "shift"])
    if how == "element":
        name, value = rng.choice([("bool", True), ("str", "0.0"), ("nan", float("nan")), ("inf", float("inf")),
                                  ("None", None), ("huge_int", 10**400), ("int", 0), ("neg", -6.0), ("zero", 0.0),
                                  ("-0.0", -0.0), ("list", [0.0])])
        values[rng.randrange(len(values))] = value
        return f"{key}[i] = {name}"
    if how == "length":
        p["normalization"][key] = values + [values[0]] if rng.random() < 0.5 else values[:-1]
    elif how == "tuple":
        p["normalization"][key] = tuple(values)
    elif how == "tensor":
        import torch

        p["normalization"][key] = torch.tensor(values, dtype=torch.float64)
    elif how == "scale_tiny":
        p["normalization"]["scale"] = [1e-300] * len(values)
    elif how == "scale_huge":
        p["normalization"]["scale"] = [1e300] * len(values)
    else:
        values[0] = values[0] + rng.choice([1e-12, 1e-6, 1.0])
    return f"{key}: {how}"


def _m_hidden(rng, p):
    value = rng.choice([[], [0], [-3], [8.0, 8], [True, 8], "8,8", [4096] * 65, [4096] * 64, [10**9], [2**64],
                        None, [[8]], (8, 8), [8, 8, 8]])
    p["architecture"]["hidden"] = value
    return f"hidden = {value!r}"[:80]


def _m_periodic(rng, p):
    n = len(p["architecture"]["periodic"])
    value = rng.choice([[0] * n, [1] + [0] * (n - 1), [True] * n, [None] * n, "f" * n, [False] * (n + 1), [],
                        tuple([False] * n)])
    p["architecture"]["periodic"] = value
    return f"periodic = {value!r}"


def _m_in_features(rng, p):
    value = rng.choice([True, 2.0, "2", 3, -1, 0, 2**64, None, [2]])
    p["architecture"]["in_features"] = value
    return f"in_features = {value!r}"


def _m_features(rng, p):
    f = p["architecture"]["features"]
    value = rng.choice([f[::-1], [1] * len(f), ["x" * 300] * len(f), f + ["extra"], f[:-1], "features",
                        [s + "\n" for s in f], ["(p-c)/s\\input{/etc/passwd}"] * len(f)])
    p["architecture"]["features"] = value
    return f"features = {str(value)[:40]}"


def _m_activation(rng, p):
    value = rng.choice(["relu", "TANH", "softplus", "silu", "tanh", ["tanh"], {"tanh": 1}, None, 1, "", "sigmoid"])
    if rng.random() < 0.1:
        import torch

        value = torch.zeros(1)
    p["architecture"]["activation"] = value
    return f"activation = {value!r}"[:80]


def _m_format_version(rng, p):
    key = rng.choice(["format", "version"])
    value = rng.choice(["pcbf-verify-model ", "PCBF-VERIFY-MODEL", 1, 1.0, True, 2, 0, -1, "1", None, 2**64,
                        ["pcbf-verify-model"]])
    p[key] = value
    return f"{key} = {value!r}"[:80]


def _weight_key(rng, p):
    return rng.choice(sorted(k for k in p["state_dict"] if isinstance(k, str)))


def _m_weights_dtype(rng, p):
    import torch

    key = _weight_key(rng, p)
    dtype = rng.choice([torch.float16, torch.bfloat16, torch.float32, torch.int32, torch.int64, torch.bool,
                        torch.uint8, torch.complex64, torch.complex128, torch.float8_e5m2])
    p["state_dict"][key] = p["state_dict"][key].to(dtype)
    return f"{key} -> {dtype}"


def _m_weights_shape(rng, p):
    import torch

    key = _weight_key(rng, p)
    t = p["state_dict"][key]
    how = rng.choice(["transpose", "unsqueeze", "truncate", "extend", "empty", "scalar", "flatten"])
    if how == "transpose":
        t = t.t().contiguous() if t.dim() == 2 else t.unsqueeze(1)
    elif how == "unsqueeze":
        t = t.unsqueeze(0)
    elif how == "truncate":
        t = t[:-1] if t.shape[0] > 1 else t[:0]
    elif how == "extend":
        t = torch.cat([t, t[:1]])
    elif how == "empty":
        t = torch.zeros(0, dtype=torch.float64)
    elif how == "scalar":
        t = torch.tensor(0.5, dtype=torch.float64)
    else:
        t = t.reshape(-1)
    p["state_dict"][key] = t
    return f"{key}: {how}"


def _m_weights_values(rng, p):
    key = _weight_key(rng, p)
    t = p["state_dict"][key].clone()
    how = rng.choice(["nan", "inf", "-inf", "1e308", "-0.0", "denormal", "scale_1e200", "scale_1e100", "scale_1e-300",
                      "zero"])
    flat = t.view(-1)
    if how in ("nan", "inf", "-inf", "1e308", "-0.0"):
        flat[rng.randrange(flat.numel())] = float(how)
    elif how == "denormal":
        flat[rng.randrange(flat.numel())] = 5e-324
    elif how.startswith("scale_"):
        t = t * float(how[6:])
    else:
        t = t * 0
    p["state_dict"][key] = t
    return f"{key}: {how}"


def _m_weights_layout(rng, p):
    import torch

    key = _weight_key(rng, p)
    t = p["state_dict"][key]
    how = rng.choice(["sparse", "meta", "expanded", "noncontiguous", "parameter", "quantized", "nested", "grad",
                      "storage_view", "list", "numpy_like"])
    if how == "sparse":
        t = t.to_sparse()
    elif how == "meta":
        t = torch.zeros(t.shape, dtype=t.dtype, device="meta")
    elif how == "expanded":
        t = t.reshape(-1)[:1].expand(t.shape) if t.numel() else t
    elif how == "noncontiguous":
        t = t.t().contiguous().t() if t.dim() == 2 else t
    elif how == "parameter":
        t = torch.nn.Parameter(t.clone())
    elif how == "quantized":
        t = torch.quantize_per_tensor(t.float(), 0.1, 0, torch.qint8)
    elif how == "nested":
        t = torch.nested.nested_tensor([t.reshape(-1).clone()])
    elif how == "grad":
        t = t.clone().requires_grad_(True)
    elif how == "storage_view":
        big = torch.zeros(t.numel() + 5, dtype=t.dtype)
        big[3:3 + t.numel()] = t.reshape(-1)
        t = big[3:3 + t.numel()].view(t.shape)
    elif how == "list":
        t = t.tolist()
    else:
        t = (t.shape, t.dtype)
    p["state_dict"][key] = t
    return f"{key}: {how}"


def _m_state_keys(rng, p):
    import torch

    sd = p["state_dict"]
    how = rng.choice(["drop", "add", "rename", "prefix", "int_key", "swap"])
    key = _weight_key(rng, p)
    if how == "drop":
        del sd[key]
    elif how == "add":
        sd["layers.9.weight"] = torch.zeros(1, 1, dtype=torch.float64)
    elif how == "rename":
        sd[key.replace("layers", "layer")] = sd.pop(key)
    elif how == "prefix":
        p["state_dict"] = {f"mlp.{k}": v for k, v in sd.items()}
    elif how == "int_key":
        sd[0] = sd.pop(key)
    else:
        keys = sorted(sd)
        a, b = rng.sample(keys, 2)
        sd[a], sd[b] = sd[b], sd[a]
    return f"state_dict: {how} {key}"


def _m_fingerprint(rng, p):
    fp = p["system"]["fingerprint"]
    how = rng.choice(["flip", "upper", "short", "long", "int", "None", "bytes", "zeros", "tensor", "spaces"])
    if how == "flip":
        i = rng.randrange(len(fp))
        fp = fp[:i] + ("0" if fp[i] != "0" else "1") + fp[i + 1:]
    elif how == "upper":
        fp = fp.upper()
    elif how == "short":
        fp = fp[:-1]
    elif how == "long":
        fp = fp + "0"
    elif how == "int":
        fp = int(fp, 16)
    elif how == "None":
        fp = None
    elif how == "bytes":
        fp = bytes.fromhex(fp)
    elif how == "zeros":
        fp = "0" * 64
    elif how == "tensor":
        import torch

        fp = torch.zeros(64, dtype=torch.uint8)
    else:
        fp = f" {fp} "
    p["system"]["fingerprint"] = fp
    return f"fingerprint: {how}"


def _m_system_ref(rng, p):
    value = rng.choice([
        "no_such_system", "os:system", "subprocess:Popen", "builtins:eval", "posix:system", "shutil:rmtree",
        "pcbf_verify.systems:get_system", "examples.user_systems:damped_cart", "", " double_integrator",
        "Double_Integrator", "../../etc/passwd", "x" * 1000, "double_integrator\n", "quadrotor", "inverted_pendulum",
        "os.path:join", "a:b:c", ":system", "os:", 42, None, ["double_integrator"],
    ])
    p["system"]["ref"] = value
    return f"ref = {value!r}"[:60]


def _m_system_params(rng, p):
    params = p["system"]["params"]
    how = rng.choice(["bogus", "str", "bool", "nan", "inf", "huge", "tensor", "list", "nonstr_key", "nested",
                      "as_list", "none", "command", "long_str"])
    name = next(iter(params), "sharpness")
    if how == "bogus":
        params["bogus"] = 1
    elif how == "str":
        params[name] = "20"
    elif how == "long_str":  # the factory's error message quotes it: it must not make error handling slow
        params[name] = "z" * 99_999
    elif how == "bool":
        params[name] = True
    elif how == "nan":
        params[name] = float("nan")
    elif how == "inf":
        params[name] = float("inf")
    elif how == "huge":
        params[name] = 10**400
    elif how == "tensor":
        import torch

        params[name] = torch.tensor(20.0)
    elif how == "list":
        params[name] = [20.0]
    elif how == "nonstr_key":
        params[1] = 20.0
    elif how == "nested":
        params[name] = {"a": {"b": [1, 2]}}
    elif how == "as_list":
        p["system"]["params"] = [20.0]
    elif how == "none":
        p["system"]["params"] = None
    else:
        p["system"]["params"] = {"command": "touch pwned"}
    return f"params: {how}"


def _nested(depth: int, leaf, kind: str):
    value = leaf
    for i in range(depth):
        value = [value] if kind == "list" or (kind == "mixed" and i % 2) else {"k": value}
    return value


def _m_deep(rng, p):
    depth = rng.choice([31, 33, 40, 100, 400, 900])
    kind = rng.choice(["list", "dict", "mixed"])
    where = rng.choice(["history", "training", "extra", "params"])
    value = _nested(depth, 1.0, kind)
    if where == "params":
        p["system"]["params"]["deep"] = value
    elif where == "extra":
        p["deep"] = value
    else:
        p[where]["deep"] = value
    return f"{kind} depth {depth} in {where}"


def _m_shared(rng, p):
    how = rng.choice(["cycle_list", "cycle_dict", "dag_bomb", "same_section", "shared_list"])
    if how == "cycle_list":
        loop: list = []
        loop.append(loop)
        p["history"]["cycle"] = loop
    elif how == "cycle_dict":
        d: dict = {}
        d["self"] = d
        p["training"]["cycle"] = d
    elif how == "dag_bomb":
        x: list = [1.0]
        for _ in range(80):
            x = [x, x]
        p["history"]["bomb"] = x
    elif how == "same_section":
        p["history"] = p["training"]
    else:
        shared = [1.0, 2.0]
        p["history"]["a"] = shared
        p["history"]["b"] = shared
    return how


def _m_wide(rng, p, quick: bool = False):
    how = rng.choice(["1e5", "1e6", "5e6_none", "long_string", "many_keys", "big_tensor"])
    if quick and how in ("1e6", "5e6_none", "many_keys"):
        how = "1e5"
    if how == "1e5":
        p["history"]["wide"] = [0.5] * 100_000
    elif how == "1e6":
        p["history"]["wide"] = list(range(1_000_000))
    elif how == "5e6_none":
        p["history"]["wide"] = [None] * 5_000_000
    elif how == "long_string":
        p["training"]["note"] = "x" * 1_000_000
    elif how == "many_keys":
        p["training"].update({f"k{i}": i for i in range(200_000)})
    else:
        import torch

        p["big"] = torch.zeros(1 << 24, dtype=torch.uint8)
    return how


def _m_swap_sections(rng, p):
    a, b = rng.sample(["system", "architecture", "normalization", "alpha", "state_dict", "training", "history"], 2)
    p[a], p[b] = p[b], p[a]
    return f"swap {a} {b}"


def _m_top_level(rng, p):
    import torch

    how = rng.choice(["list", "tensor", "str", "None", "ordered", "counter", "tuple", "int", "nested"])
    value = {
        "list": [p], "tensor": torch.zeros(3), "str": "pcbf-verify-model", "None": None,
        "ordered": collections.OrderedDict(p), "counter": collections.Counter({"format": 1}), "tuple": (p,),
        "int": 1, "nested": {"model": p},
    }[how]
    return how, value


def _m_free_form(rng, p):
    section = rng.choice(["training", "history", "loop", "hard_set"])
    name, value = hostile_value(rng)
    key = rng.choice(["lr", "seed", "method", "loss_vol", "note", "iterations"])
    if section in ("loop", "hard_set"):
        if "loop" in p and section == "loop" and isinstance(p["loop"], dict):
            sub = rng.choice(["rounds", "best", "config", "hard_set"])
            if sub == "rounds" and p["loop"].get("rounds"):
                row = p["loop"]["rounds"][0]
                row[rng.choice(sorted(row))] = value
            else:
                p["loop"][sub] = value
            return f"loop.{sub} = {name}"
        p[section] = value
        return f"{section} = {name}"
    if section == "history" and rng.random() < 0.5 and p["history"]:
        series = rng.choice(sorted(p["history"]))
        if isinstance(p["history"][series], list) and p["history"][series]:
            p["history"][series][-1] = value
            return f"history.{series}[-1] = {name}"
    p[section][key] = value
    return f"{section}.{key} = {name}"


def _m_marker(rng, p):
    where = rng.choice(["history", "training", "top", "params", "state_dict"])
    bomb = Marker(f"s{rng.randrange(10**9)}")
    if where == "top":
        p["evil"] = bomb
    elif where == "params":
        p["system"]["params"]["evil"] = bomb
    else:
        p[where]["evil"] = bomb
    return f"code-running object in {where}"


STRUCTURAL = {
    "drop_key": _m_drop_key,
    "add_key": _m_add_key,
    "nonstr_key": _m_nonstr_key,
    "rename_key": _m_rename_key,
    "change_type": _m_change_type,
    "section_type": _m_section_type,
    "gamma": _m_gamma,
    "alpha_kind": _m_alpha_kind,
    "normalization": _m_normalization,
    "hidden": _m_hidden,
    "periodic": _m_periodic,
    "in_features": _m_in_features,
    "features": _m_features,
    "activation": _m_activation,
    "format_version": _m_format_version,
    "weights_dtype": _m_weights_dtype,
    "weights_shape": _m_weights_shape,
    "weights_values": _m_weights_values,
    "weights_layout": _m_weights_layout,
    "state_keys": _m_state_keys,
    "fingerprint": _m_fingerprint,
    "system_ref": _m_system_ref,
    "system_params": _m_system_params,
    "deep": _m_deep,
    "shared": _m_shared,
    "wide": _m_wide,
    "swap_sections": _m_swap_sections,
    "top_level": _m_top_level,
    "free_form": _m_free_form,
    "marker": _m_marker,
}


# ----------------------------------------------------------------------------- byte-level mutations


def _zip_entries(data: bytes):
    """(name, offset of the entry's data, size) for every entry, from the central directory."""
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        out = []
        for info in archive.infolist():
            start = info.header_offset
            name_len, extra_len = struct.unpack("<HH", data[start + 26:start + 30])
            out.append((info.filename, start + 30 + name_len + extra_len, info.compress_size, info.header_offset))
        return out


def _rezip(data: bytes, replace) -> bytes:
    """Rewrite the archive with valid checksums, each entry's bytes passed through ``replace(name, bytes)``."""
    src = zipfile.ZipFile(io.BytesIO(data))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            new = replace(info.filename, src.read(info.filename))
            if new is not None:
                dst.writestr(info.filename, new)
    return out.getvalue()


def _pickle_of(data: bytes) -> tuple[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        name = next(n for n in archive.namelist() if n.endswith("data.pkl"))
        return name, archive.read(name)


def _b_bitflip(rng, data: bytes, p):
    buf = bytearray(data)
    for _ in range(rng.choice([1, 1, 2, 4, 8, 32])):
        i = rng.randrange(len(buf))
        buf[i] ^= 1 << rng.randrange(8)
    return "bit flips", bytes(buf)


def _b_overwrite(rng, data, p):
    buf = bytearray(data)
    i = rng.randrange(len(buf))
    n = rng.choice([1, 4, 16, 256])
    fill = rng.choice([b"\x00", b"\xff", None])
    buf[i:i + n] = (fill * n) if fill else rng.randbytes(n)
    return f"overwrite {n}", bytes(buf[: len(data)])


def _b_truncate(rng, data, p):
    cut = rng.choice([0, 1, 2, 4, 22, rng.randrange(len(data)), len(data) - rng.randrange(1, 64)])
    return f"truncate at {cut}", data[:max(cut, 0)]


def _b_insert(rng, data, p):
    i = rng.randrange(len(data))
    n = rng.choice([1, 3, 64, 4096])
    return f"insert {n}", data[:i] + rng.randbytes(n) + data[i:]


def _b_delete(rng, data, p):
    i = rng.randrange(len(data))
    n = rng.choice([1, 8, 512])
    return f"delete {n}", data[:i] + data[i + n:]


def _b_zip_entry(rng, data, p):
    """Corrupt one entry's stored bytes in place (the checksum no longer matches)."""
    entries = _zip_entries(data)
    name, offset, size, _ = rng.choice(entries)
    if size == 0:
        raise Skip
    buf = bytearray(data)
    for _ in range(rng.choice([1, 3, 10])):
        i = offset + rng.randrange(size)
        buf[i] = rng.randrange(256)
    return f"entry {name.split('/', 1)[-1]} corrupted", bytes(buf)


def _b_zip_header(rng, data, p):
    """Damage a field of a local header, the central directory or its end record."""
    buf = bytearray(data)
    entries = _zip_entries(data)
    where = rng.choice(["local", "central", "eocd"])
    if where == "local":
        _, _, _, start = rng.choice(entries)
        field = rng.choice([(8, 2), (14, 4), (18, 4), (22, 4), (26, 2), (28, 2)])  # method, crc, sizes, lengths
        pos = start + field[0]
    elif where == "central":
        cd = data.rfind(b"PK\x01\x02")
        if cd < 0:
            raise Skip
        field = rng.choice([(10, 2), (16, 4), (20, 4), (24, 4), (28, 2), (30, 2), (42, 4)])
        pos = cd + field[0]
    else:
        eocd = data.rfind(b"PK\x05\x06")
        if eocd < 0:
            raise Skip
        field = rng.choice([(8, 2), (10, 2), (12, 4), (16, 4), (20, 2)])
        pos = eocd + field[0]
    value = rng.choice([0, 1, 8, 0xFFFF, 0xFFFFFFFF, rng.randrange(1 << 32)])
    buf[pos:pos + field[1]] = (value & ((1 << (8 * field[1])) - 1)).to_bytes(field[1], "little")
    return f"{where} header field +{field[0]} = {value}", bytes(buf)


def _saved(payload, protocol: int) -> bytes:
    import torch

    buf = io.BytesIO()
    torch.save(payload, buf, pickle_protocol=protocol)
    return buf.getvalue()


def _b_protocol(rng, data, p):
    """The base payload saved with another pickle protocol (framing, memoize opcodes): still a valid file."""
    protocol = rng.choice([2, 3, 4, 5])
    return f"pickle protocol {protocol}", _saved(p, protocol)


def _b_pickle_bytes(rng, data, p):
    """Mutate the pickle itself and re-zip with valid checksums: the damage reaches the unpickler."""
    protocol = rng.choice([2, 2, 4, 5])
    if protocol != 2:
        data = _saved(p, protocol)
    name, pkl = _pickle_of(data)
    buf = bytearray(pkl)
    how = rng.choice(["flip", "truncate", "dup", "opcode"])
    if how == "flip":
        for _ in range(rng.choice([1, 2, 8])):
            buf[rng.randrange(len(buf))] = rng.randrange(256)
    elif how == "truncate":
        buf = buf[: rng.randrange(len(buf))]
    elif how == "dup":
        i, j = sorted(rng.randrange(len(buf)) for _ in range(2))
        buf[j:j] = buf[i:i + 64]
    else:
        ops = [b"cos\nsystem\n", b"cbuiltins\neval\n", b"\x93", b"R", b"b", b"i", b"(", b")", b"]", b"}", b"s", b"a",
               b"e", b"u", b"0", b"1", b"2", b"t", b"\x85", b"\x86", b"\x87", b"Q", b"P", b"h\xff", b"j\xff\xff\xff\x7f",
               b"J\xff\xff\xff\xff", b"\x8a\x08" + b"\xff" * 8, b"X\xff\xff\xff\x7f", b"\x8c\xff", b"G" + b"\x7f\xf8" + b"\0" * 6,
               b"\x95" + b"\xff" * 8, b"."]
        i = rng.randrange(len(buf))
        buf[i:i] = rng.choice(ops)
    new = bytes(buf)
    return f"pickle (protocol {protocol}): {how}", _rezip(data, lambda n, b: new if n == name else b)


def _b_pickle_deep(rng, data, p, quick: bool = False):
    """Pickle surgery: nesting far deeper than torch.save can write (iterative opcodes)."""
    import torch

    marker = "FUZZ_DEEP_MARKER_0123456789"
    q = copy.deepcopy(p)
    where = rng.choice(["history", "training", "top", "params"])
    if where == "top":
        q["deep"] = marker
    elif where == "params":
        q["system"]["params"]["deep"] = marker
    else:
        q[where]["deep"] = marker
    buf = io.BytesIO()
    torch.save(q, buf)
    saved = buf.getvalue()
    name, pkl = _pickle_of(saved)
    encoded = marker.encode()
    i = pkl.find(encoded)
    depth = rng.choice([10**3, 10**4, 10**5, 10**6])
    depth = min(depth, 10**4) if quick else depth
    kind = rng.choice(["list", "tuple", "dict"])
    if kind == "list":
        deep = b"]" * depth + b"a" * (depth - 1)
    elif kind == "tuple":  # ((([],),),): TUPLE1 wraps the top of the stack
        deep = b"]" + b"\x85" * depth
    else:  # {"": {"": ...}}: EMPTY_DICT, key, ... SETITEM from the inside out
        deep = (b"}" + b"X\x00\x00\x00\x00") * depth + b"}" + b"s" * depth
    header = pkl[i - 5:i]
    if not header.startswith(b"X"):
        raise Skip
    new = pkl[: i - 5] + deep + pkl[i + len(encoded):]
    return f"pickle: {kind} depth {depth} in {where}", _rezip(saved, lambda n, b: new if n == name else b)


def _b_storage(rng, data, p):
    """Replace a tensor storage record with fewer or more bytes, re-zipped with valid checksums."""
    entries = [e for e in _zip_entries(data) if "/data/" in e[0]]
    if not entries:
        raise Skip
    name = rng.choice(entries)[0]
    how = rng.choice(["shorter", "empty", "longer", "remove"])

    def replace(n, b):
        if n != name:
            return b
        if how == "shorter":
            return b[: len(b) // 2]
        if how == "empty":
            return b""
        if how == "longer":
            return b + b"\x00" * 64
        return None

    return f"storage {how}", _rezip(data, replace)


def _b_records(rng, data, p):
    """Damage the small records: version, byteorder, format version."""
    which = rng.choice(["version", "byteorder", ".format_version", ".storage_alignment"])
    value = rng.choice([b"99", b"big", b"", b"\xff\xfe", b"1\n2", b"-1", b"999999999999999999999"])
    return f"{which} = {value!r}", _rezip(data, lambda n, b: value if n.endswith("/" + which) else b)


def _b_tiny(rng, data, p):
    value = rng.choice([b"", b"PK", b"PK\x03\x04", b"PK\x05\x06" + b"\0" * 18, b"\x80\x02}q\x00.", b"\x80\x04N.",
                        b"not a model\n", rng.randbytes(100)])
    return f"tiny {value[:8]!r}", value


BYTE_LEVEL = {
    "bitflip": _b_bitflip,
    "overwrite": _b_overwrite,
    "truncate": _b_truncate,
    "insert": _b_insert,
    "delete": _b_delete,
    "zip_entry": _b_zip_entry,
    "zip_header": _b_zip_header,
    "pickle_bytes": _b_pickle_bytes,
    "pickle_deep": _b_pickle_deep,
    "protocol": _b_protocol,
    "storage": _b_storage,
    "records": _b_records,
    "tiny": _b_tiny,
}
KINDS = sorted(STRUCTURAL) + sorted(BYTE_LEVEL)


# ----------------------------------------------------------------------------- mutants


class Bases:
    """The base files' bytes and loaded payloads (loaded once per process)."""

    def __init__(self, paths: list[Path]):
        import torch

        self.paths = [Path(p) for p in paths]
        self.data = [p.read_bytes() for p in self.paths]
        self.payloads = [torch.load(io.BytesIO(d), weights_only=True) for d in self.data]


QUICK_KINDS = ("wide", "pickle_deep")  # their largest sizes take seconds each; ``quick`` caps them


def make_mutant(bases: Bases, seed: int, index: int, quick: bool = False) -> dict:
    """Mutant ``index``: {"kind", "family", "base", "detail", "data"}; depends only on seed, index and the bases.

    ``quick`` (the test suite's run) caps the sizes of the slowest mutations; the draws stay the same.
    """
    import warnings

    import torch

    rng = random.Random(f"pcbf-fuzz:{seed}:{index}")
    base = rng.randrange(len(bases.paths))
    for _attempt in range(20):
        kind = rng.choice(KINDS)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # torch's beta-feature notes while building odd tensors
                extra = {"quick": True} if quick and kind in QUICK_KINDS else {}
                if kind in BYTE_LEVEL:
                    detail, data = BYTE_LEVEL[kind](rng, bases.data[base], bases.payloads[base], **extra)
                    family = "byte"
                else:
                    payload = copy.deepcopy(bases.payloads[base])
                    result = STRUCTURAL[kind](rng, payload, **extra)
                    if isinstance(result, tuple):  # the whole top level replaced
                        detail, payload = result
                    else:
                        detail = result
                    buf = io.BytesIO()
                    torch.save(payload, buf)
                    data = buf.getvalue()
                    family = "structural"
        except (Skip, RecursionError, RuntimeError, TypeError, ValueError, IndexError, KeyError,
                AttributeError, pickle.PicklingError):
            continue  # torch.save refused the object, or the draw did not fit this base file
        return {"index": index, "kind": kind, "family": family, "base": bases.paths[base].name, "detail": str(detail),
                "data": data}
    raise RuntimeError(f"mutant {index}: no mutation could be made in 20 draws")


# ----------------------------------------------------------------------------- the loader, in a worker


_WORKER: dict = {}


def _worker_init(base_paths: list[str], memory_bytes: int | None, marker_dir: str) -> None:
    import resource
    import warnings

    os.environ[MARKER_ENV] = marker_dir
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if memory_bytes:
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        limit = memory_bytes if hard == resource.RLIM_INFINITY else min(memory_bytes, hard)
        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    import torch

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    _WORKER["bases"] = Bases([Path(p) for p in base_paths])
    _WORKER["folder"] = Path(tempfile.mkdtemp(prefix="pcbf-fuzz-"))


class _Alarm(Exception):
    pass


def _on_alarm(signum, frame):
    raise _Alarm


def classify_load(path: Path, timeout: float) -> tuple[str, str, float]:
    """(class, message, seconds) of load_model(path) under a SIGALRM timeout."""
    import signal

    from pcbf_verify.checkpoint import load_model
    from pcbf_verify.errors import InputError

    previous = signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    start = time.perf_counter()
    try:
        load_model(path)
        cls, message = "accepted", ""
    except _Alarm:
        cls, message = "HANG", f"no answer within {timeout:g} s"
    except InputError as exc:
        message = str(exc)
        one_line = message and "\n" not in message and "\r" not in message and str(path) in message
        cls = "rejected" if one_line else "TRACEBACK"
        if not one_line:
            message = "InputError not on one line naming the file: " + repr(message[:300])
    except BaseException as exc:  # noqa: BLE001 - anything but InputError is a finding
        import traceback

        frames = traceback.extract_tb(exc.__traceback__)
        at = f"{Path(frames[-1].filename).name}:{frames[-1].lineno}" if frames else "?"
        cls, message = "TRACEBACK", f"{type(exc).__name__} at {at}: {str(exc)[:300]}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    return cls, " ".join(message.split())[:400], time.perf_counter() - start


def _run_chunk(seed: int, indices: list[int], timeout: float) -> list[dict]:
    bases, folder = _WORKER["bases"], _WORKER["folder"]
    rows = []
    for index in indices:
        mutant = make_mutant(bases, seed, index)
        path = folder / f"mutant-{index}.pt"
        path.write_bytes(mutant.pop("data"))
        cls, message, seconds = classify_load(path, timeout)
        path.unlink()
        rows.append({**mutant, "class": cls, "message": message, "seconds": round(seconds, 4)})
    return rows


def fuzz_in_process(base_paths: list[Path], indices, seed: int = 0, timeout: float = 20.0, quick: bool = True,
                    folder: Path | None = None) -> list[dict]:
    """The loader on mutants ``indices`` in this process (SIGALRM timeouts, no memory cap): for the test suite."""
    import warnings

    bases = Bases(base_paths)
    folder = Path(folder or tempfile.mkdtemp(prefix="pcbf-fuzz-"))
    marker_dir = folder / "markers"
    marker_dir.mkdir(parents=True, exist_ok=True)
    previous = os.environ.get(MARKER_ENV)
    os.environ[MARKER_ENV] = str(marker_dir)
    rows = []
    try:
        for index in indices:
            mutant = make_mutant(bases, seed, index, quick=quick)
            path = folder / f"mutant-{index}.pt"
            path.write_bytes(mutant.pop("data"))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cls, message, seconds = classify_load(path, timeout)
            path.unlink()
            rows.append({**mutant, "class": cls, "message": message, "seconds": round(seconds, 4)})
    finally:
        if previous is None:
            os.environ.pop(MARKER_ENV, None)
        else:
            os.environ[MARKER_ENV] = previous
    rows += [{"index": -1, "class": "EXECUTED", "message": name} for name in sorted(os.listdir(marker_dir))]
    return rows


def _run_isolated(base_paths, seed: int, index: int, timeout: float, memory_bytes, marker_dir) -> dict:
    """One mutant in its own process with a hard wall-clock limit: tells a HANG or CRASH from the rest."""
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]); from benchmarks import fuzz_models as f; "
        "f._worker_init(json.loads(sys.argv[2]), json.loads(sys.argv[3]), sys.argv[4]); "
        "print(json.dumps(f._run_chunk(int(sys.argv[5]), [int(sys.argv[6])], float(sys.argv[7]))[0]))"
    )
    argv = [sys.executable, "-c", code, str(ROOT), json.dumps([str(p) for p in base_paths]), json.dumps(memory_bytes),
            marker_dir, str(seed), str(index), str(timeout)]
    try:
        run = subprocess.run(argv, capture_output=True, text=True, timeout=timeout * 3 + 60)
    except subprocess.TimeoutExpired:
        return {"index": index, "class": "HANG", "message": f"the process did not finish within {timeout * 3 + 60:g} s"}
    if run.returncode != 0 or not run.stdout.strip():
        return {"index": index, "class": "CRASH", "message": f"exit {run.returncode}: {run.stderr.strip()[-300:]}"}
    return json.loads(run.stdout.strip().splitlines()[-1])


def fuzz_loader(base_paths: list[Path], mutants: int, seed: int = 0, workers: int = 2, timeout: float = 20.0,
                chunk: int = 25, memory_bytes: int | None = 4 << 30, indices=None, marker_dir: str | None = None,
                progress=None) -> list[dict]:
    """Classify mutants 0..mutants-1 (or ``indices``) with load_model in worker processes; rows in index order."""
    import multiprocessing

    marker_dir = marker_dir or tempfile.mkdtemp(prefix="pcbf-fuzz-markers-")
    indices = list(range(mutants)) if indices is None else list(indices)
    chunks = [indices[i:i + chunk] for i in range(0, len(indices), chunk)]
    rows: dict[int, dict] = {}
    pending = list(chunks)
    context = multiprocessing.get_context("spawn")
    while pending:
        retry: list[list[int]] = []
        with ProcessPoolExecutor(workers, mp_context=context, initializer=_worker_init,
                                 initargs=([str(p) for p in base_paths], memory_bytes, marker_dir)) as pool:
            futures = {pool.submit(_run_chunk, seed, c, timeout): c for c in pending}
            for future, c in futures.items():
                try:
                    for row in future.result(timeout=len(c) * timeout * 2 + 120):
                        rows[row["index"]] = row
                    if progress:
                        progress(len(rows), len(indices))
                except (BrokenProcessPool, TimeoutError, OSError):
                    retry.append(c)
            if retry:
                for process in list(getattr(pool, "_processes", {}).values()):
                    process.kill()
        pending = []
        for c in retry:  # a worker died or stalled: each mutant of the chunk alone, with a hard limit
            for index in c:
                if index not in rows:
                    row = _run_isolated(base_paths, seed, index, timeout, memory_bytes, marker_dir)
                    rows[index] = {**_describe(base_paths, seed, index), **row}
    executed = sorted(os.listdir(marker_dir))
    for name in executed:
        rows.setdefault(-1, {"index": -1, "class": "EXECUTED", "message": name})
    shutil.rmtree(marker_dir, ignore_errors=True)
    return [rows[i] for i in sorted(rows)]


def _describe(base_paths, seed: int, index: int) -> dict:
    mutant = make_mutant(Bases(base_paths), seed, index)
    mutant.pop("data")
    return mutant


# ----------------------------------------------------------------------------- the CLI


def certify_command() -> list[str]:
    script = Path(sys.executable).parent / "pcbf-certify"
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from pcbf_verify.app.certify_cmd import certify_main; raise SystemExit(certify_main())"]


CLI_FLAGS = ["--quiet", "--grid", "50", "--starts", "2", "--proof-seconds", "5", "--no-closed-loop"]


def run_cli(mutant: dict, folder: Path, timeout: float) -> dict:
    """pcbf-certify on one mutant in its own folder; the checks of the module docstring."""
    folder.mkdir(parents=True)
    model = folder / "model.pt"
    model.write_bytes(mutant["data"])
    out = folder / "report"
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "PCBF_VERIFY_CACHE": str(folder / "cache"), MARKER_ENV: str(folder)}
    start = time.perf_counter()
    row = {k: mutant[k] for k in ("index", "kind", "family", "base", "detail")}
    try:
        run = subprocess.run([*certify_command(), str(model), *CLI_FLAGS, "--out", str(out)], capture_output=True,
                             text=True, env=env, timeout=timeout, cwd=folder)
    except subprocess.TimeoutExpired:
        return {**row, "class": "HANG", "code": None, "stderr": "", "seconds": timeout}
    seconds = time.perf_counter() - start
    err = run.stderr
    lines = err.splitlines()
    problems = []
    if run.returncode == 4:
        problems.append("INTERNAL")
    if run.returncode not in CLI_OK_CODES:
        problems.append("BADCODE")
    if "Traceback" in err:
        problems.append("TRACEBACK")
    if run.returncode == 2 and not (len(lines) == 1 and lines[0].startswith("pcbf-certify: error: ")):
        problems.append("BADERROR")
    if run.returncode in (0, 1, 3, 5) and err.strip():
        problems.append("NOISY")
    if run.stdout.strip():
        problems.append("STDOUT")  # --quiet without --json prints nothing
    left = sorted(p.name for p in folder.iterdir() if p.name not in ("model.pt", "report", "cache"))
    if run.returncode == 2 and out.exists():
        problems.append("LEFTOVER")
    if run.returncode in (0, 1, 3, 5) and not (out / "certificate.json").is_file():
        problems.append("LEFTOVER")
    if out.exists():
        left += [f"report/{p.name}" for p in out.rglob("*") if p.name.startswith(".") or p.name.endswith(".tmp")]
    if left:
        problems.append("LEFTOVER")
    cls = problems[0] if problems else "ok"
    shutil.rmtree(folder, ignore_errors=True)
    return {**row, "class": cls, "problems": problems, "code": run.returncode, "seconds": round(seconds, 2),
            "stderr": " | ".join(lines[-3:])[:400], "left": left[:5]}


def choose_cli(rows: list[dict], count: int, seed: int) -> list[int]:
    """Accepted structural mutants first (up to half), then accepted byte-level ones, then a random sample."""
    rng = random.Random(f"pcbf-fuzz-cli:{seed}")
    accepted_s = [r["index"] for r in rows if r["class"] == "accepted" and r.get("family") == "structural"]
    accepted_b = [r["index"] for r in rows if r["class"] == "accepted" and r.get("family") == "byte"]
    chosen = rng.sample(accepted_s, min(len(accepted_s), count // 2))
    chosen += rng.sample(accepted_b, min(len(accepted_b), count // 8))
    rest = [r["index"] for r in rows if r["index"] >= 0 and r["index"] not in set(chosen)]
    chosen += rng.sample(rest, min(len(rest), count - len(chosen)))
    return sorted(chosen)


def fuzz_cli(base_paths, seed: int, indices: list[int], workers: int = 2, timeout: float = 180.0,
             progress=None) -> list[dict]:
    bases = Bases(base_paths)
    top = Path(tempfile.mkdtemp(prefix="pcbf-fuzz-cli-"))
    results = []

    def one(index):
        return run_cli(make_mutant(bases, seed, index), top / f"m{index}", timeout)

    with ThreadPoolExecutor(workers) as pool:
        for row in pool.map(one, indices):
            results.append(row)
            if progress:
                progress(len(results), len(indices))
    leftovers = sorted(p.name for p in top.iterdir())
    shutil.rmtree(top, ignore_errors=True)
    if leftovers:
        results.append({"index": -1, "class": "LEFTOVER", "problems": ["LEFTOVER"], "left": leftovers[:10]})
    return results


# ----------------------------------------------------------------------------- the report


def summarize_loader(rows: list[dict]) -> dict:
    counts = collections.Counter(r["class"] for r in rows)
    by_kind: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for r in rows:
        by_kind[r.get("kind", "?")][r["class"]] += 1
    examples: dict[str, list[str]] = collections.defaultdict(list)
    for r in rows:
        if r["class"] == "rejected" and len(examples[r["kind"]]) < 2:
            short = r["message"].split(": ", 1)[-1][:160]
            if short not in examples[r["kind"]]:
                examples[r["kind"]].append(short)
    seconds = [r.get("seconds", 0.0) for r in rows]
    slow = sorted(rows, key=lambda r: -r.get("seconds", 0.0))[:5]
    return {
        "counts": {k: counts.get(k, 0) for k in ("accepted", "rejected", *FAILURES, "EXECUTED")},
        "by_kind": {k: dict(v) for k, v in sorted(by_kind.items())},
        "failures": [r for r in rows if r["class"] not in ("accepted", "rejected")][:100],
        "rejection_examples": dict(examples),
        "seconds_per_mutant": {"mean": sum(seconds) / max(len(seconds), 1), "max": max(seconds, default=0.0)},
        "slowest": [{k: r.get(k) for k in ("index", "kind", "detail", "class", "seconds")} for r in slow],
    }


def summarize_cli(rows: list[dict]) -> dict:
    counts = collections.Counter(r["class"] for r in rows)
    codes = collections.Counter(str(r.get("code")) for r in rows)
    return {
        "runs": len(rows),
        "counts": dict(counts),
        "exit_codes": dict(sorted(codes.items())),
        "failures": [r for r in rows if r["class"] != "ok"][:100],
        "seconds": {"total": sum(r.get("seconds") or 0 for r in rows),
                    "max": max((r.get("seconds") or 0 for r in rows), default=0)},
    }


def markdown(result: dict) -> str:
    from benchmarks.machine import machine_line

    loader, cli = result["loader"], result.get("cli")
    c = loader["counts"]
    lines = [
        "# Model-file fuzzing",
        "",
        f"Machine: {machine_line(result['machine'])}. Command: `{result['command']}`; seed {result['seed']}.",
        f"Base files: {', '.join(result['base_models'])}.",
        "",
        f"**Loader** (`load_model` in {result['workers']} worker processes, {result['timeout_s']:g} s per mutant): "
        f"{result['mutants']} mutants in {result['seconds']['loader']:.0f} s — accepted {c['accepted']}, "
        f"rejected with one line {c['rejected']}, **TRACEBACK {c['TRACEBACK']}, HANG {c['HANG']}, "
        f"CRASH {c['CRASH']}**, code executed {c['EXECUTED']}. Slowest mutant "
        f"{loader['seconds_per_mutant']['max']:.2f} s (mean {1000 * loader['seconds_per_mutant']['mean']:.1f} ms).",
        "",
        "| mutation | family | accepted | rejected | TRACEBACK | HANG | CRASH |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for kind, counts in loader["by_kind"].items():
        family = "byte" if kind in BYTE_LEVEL else "structural"
        lines.append(f"| {kind} | {family} | {counts.get('accepted', 0)} | {counts.get('rejected', 0)} | "
                     f"{counts.get('TRACEBACK', 0)} | {counts.get('HANG', 0)} | {counts.get('CRASH', 0)} |")
    if cli:
        lines += [
            "",
            f"**CLI** (`pcbf-certify MUTANT {' '.join(CLI_FLAGS)} --out DIR`, subprocess, "
            f"{result['cli_timeout_s']:g} s limit): {cli['runs']} runs in {result['seconds']['cli']:.0f} s; "
            f"classes {cli['counts']}; exit codes {cli['exit_codes']}.",
            "Checked: exit code in {0, 1, 2, 3, 5}; no traceback; exit 2 prints exactly one `pcbf-certify: error:` "
            "line; other exits print nothing on stderr (--quiet); no temporary file or half-written report folder.",
            f"The subset: up to half accepted structural mutants, an eighth accepted byte-level ones, the rest drawn "
            f"at random (mostly refused). It is {cli['runs']} runs, not more, because a run of an accepted mutant "
            "takes 15-40 s on this machine (grid, IPOPT, emptiness check, a 5 s proof, report and figures).",
        ]
    failures = loader["failures"] + (cli["failures"] if cli else [])
    if failures:
        lines += ["", "Findings:", ""]
        lines += [f"- mutant {f.get('index')} ({f.get('kind')}: {f.get('detail')}): {f['class']} "
                  f"{f.get('message') or f.get('stderr') or ''}"[:300] for f in failures[:30]]
    lines += ["", f"Total wall time {result['seconds']['total']:.0f} s.", ""]
    return "\n".join(lines)


MAX_MUTANTS = 1_000_000  # 100 times the default: each mutant's row is held until the end, and days of loading


def main(argv=None) -> int:
    from benchmarks.machine import machine
    from pcbf_verify.app.cluster_args import MAX_LOCAL_WORKERS
    from pcbf_verify.app.common import ArgumentParser, float_in, int_at_least
    from pcbf_verify.checkpoint import load_model

    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", action="append", default=None,
                   help=f"valid model file to mutate (repeatable; default {DEFAULT_MODEL.relative_to(ROOT)})")
    p.add_argument("--mutants", type=int_at_least(1, MAX_MUTANTS), default=10_000)
    p.add_argument("--cli", type=int_at_least(0), default=60,
                   help="mutants also run through pcbf-certify (0: none; default 60: an accepted mutant's run takes "
                   "15-40 s on 2 cores, so 60 keeps the whole run near 15 minutes)")
    p.add_argument("--seed", type=int_at_least(0), default=0)
    p.add_argument("--workers", type=int_at_least(1, MAX_LOCAL_WORKERS), default=2)
    p.add_argument("--timeout", type=float_in(0.0, strict=True), default=20.0, help="seconds per mutant in the loader")
    p.add_argument("--cli-timeout", type=float_in(0.0, strict=True), default=240.0,
                   help="seconds per pcbf-certify run")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = p.parse_args(argv)
    for model in args.model or []:
        load_model(model)  # the mutants are made from valid model files: a bad one is one line, before any work
    info = machine()
    start = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="pcbf-fuzz-bases-"))
    bases = make_base_models(work, None) + [Path(m) for m in (args.model or [DEFAULT_MODEL])]
    bases = sorted(bases, key=lambda b: b.name)

    def say(stage):
        def report(done, total):
            if done == total or done % max(total // 20, 1) == 0:
                print(f"  {stage}: {done}/{total} ({time.perf_counter() - start:.0f} s)", file=sys.stderr, flush=True)
        return report

    rows = fuzz_loader(bases, args.mutants, seed=args.seed, workers=args.workers, timeout=args.timeout,
                       progress=say("loader"))
    loader_seconds = time.perf_counter() - start
    cli_rows: list[dict] = []
    if args.cli > 0:
        cli_rows = fuzz_cli(bases, args.seed, choose_cli(rows, args.cli, args.seed), workers=args.workers,
                            timeout=args.cli_timeout, progress=say("cli"))
    total = time.perf_counter() - start
    shown = []
    for b in bases:
        try:
            shown.append(str(b.relative_to(ROOT)))
        except ValueError:
            shown.append(f"{b.name} (untrained, written by save_model)")
    result = {
        "machine": info,
        "command": " ".join(["python benchmarks/fuzz_models.py", *(argv if argv is not None else sys.argv[1:])]),
        "seed": args.seed,
        "mutants": args.mutants,
        "workers": args.workers,
        "timeout_s": args.timeout,
        "cli_timeout_s": args.cli_timeout,
        "base_models": shown,
        "seconds": {"loader": loader_seconds, "cli": total - loader_seconds, "total": total},
        "loader": summarize_loader(rows),
        "cli": summarize_cli(cli_rows) if cli_rows else None,
    }
    shutil.rmtree(work, ignore_errors=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fuzz_models.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    text = markdown(result)
    (out / "fuzz_models.md").write_text(text)
    print(text)
    bad = sum(result["loader"]["counts"][k] for k in (*FAILURES, "EXECUTED"))
    bad += sum(1 for r in cli_rows if r["class"] != "ok")
    return 1 if bad else 0


if __name__ == "__main__":
    from pcbf_verify.app.common import run_guarded

    raise SystemExit(run_guarded("fuzz_models", main))
