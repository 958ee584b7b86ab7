"""Issue 10, item 9: the small validation gaps, each closed with one clear line (or a documented normalization).

* model files: ``gamma`` as "1.0" or True, a bool in ``center``, float16 weights, and the rest of the
  type audit of pcbf_verify.checkpoint (exact types, dtypes, layouts, sizes, nesting, unknown keys);
* ``--margin -0`` is read as 0: no "-0" in the claim or the certificate;
* ``pcbf-certify --quiet`` prints nothing on stderr for a model whose weights overflow;
* pcbf-train's per-round lines reach a log file as each round ends (flushed, on stdout).
"""

from __future__ import annotations

import copy
import io
import math
import os
import re
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
import torch

import pcbf_verify
from pcbf_verify.barrier import Alpha, NeuralBarrier
from pcbf_verify.checkpoint import load_model, model_payload
from pcbf_verify.errors import InputError
from pcbf_verify.systems import get_system

# The tree whose modules these tests import (a worktree of an older commit, or this one).
TREE = Path(pcbf_verify.__file__).resolve().parents[1]
EXAMPLE = TREE / "reports" / "double_integrator" / "model.pt"
TRAINING = {"method": "pareto", "seed": 0}
HISTORY = {"loss_vol": [0.5, 0.25]}


@pytest.fixture(scope="module")
def barrier() -> NeuralBarrier:
    torch.manual_seed(0)
    return NeuralBarrier(get_system("double_integrator"), hidden=(6, 5), activation="softplus", alpha=Alpha(gamma=0.5))


@pytest.fixture
def payload(barrier) -> dict:
    return copy.deepcopy(model_payload(barrier, TRAINING, HISTORY))


def refused(path: Path, pattern: str) -> str:
    with pytest.raises(InputError) as info:
        load_model(path)
    message = str(info.value)
    assert "\n" not in message and "\r" not in message and str(path) in message, repr(message)
    assert pattern in message, message
    return message


def saved(tmp_path: Path, payload, name: str = "model.pt") -> Path:
    path = tmp_path / name
    torch.save(payload, path)
    return path


# --- the four named gaps ---------------------------------------------------------------------------


@pytest.mark.parametrize("gamma", ["1.0", True, False, None, [1.0]])
def test_gamma_must_be_a_number_not_a_string_or_bool(tmp_path, payload, gamma):
    payload["alpha"]["gamma"] = gamma
    refused(saved(tmp_path, payload), "alpha.gamma must be a number")


def test_gamma_as_int_is_that_float(tmp_path, payload):
    payload["alpha"]["gamma"] = 2
    loaded = load_model(saved(tmp_path, payload))
    assert loaded.barrier.alpha.gamma == 2.0 and type(loaded.barrier.alpha.gamma) is float


@pytest.mark.parametrize("key", ["center", "scale"])
@pytest.mark.parametrize("value", [True, False, "0.0", None])
def test_normalization_entries_are_numbers_not_bools_or_strings(tmp_path, payload, key, value):
    payload["normalization"][key][1] = value
    refused(saved(tmp_path, payload), f"normalization.{key} must be a list of 2 numbers")


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float8_e4m3fn])
def test_narrow_float_weights_are_refused_not_converted(tmp_path, payload, dtype):
    payload["state_dict"]["layers.1.weight"] = payload["state_dict"]["layers.1.weight"].to(dtype)
    message = refused(saved(tmp_path, payload), str(dtype).replace("torch.", ""))
    assert "float64 or float32" in message or "real floating point" in message  # float8: not a dtype files hold


def test_float32_weights_are_widened_exactly(tmp_path, payload, barrier):
    # Documented: float32 weights are read as the float64 values they are (widening is exact).
    payload["state_dict"] = {k: v.float() for k, v in payload["state_dict"].items()}
    loaded = load_model(saved(tmp_path, payload))
    for mine, original in zip(loaded.barrier.mlp.layers, barrier.mlp.layers):
        assert mine.weight.dtype == mine.bias.dtype == torch.float64
        assert torch.equal(mine.weight, original.weight.detach().float().double())
        assert torch.equal(mine.bias, original.bias.detach().float().double())


def test_margin_minus_zero_is_read_as_zero():
    from certify.certification import claim_text
    from pcbf_verify.app.certify_cmd import certify_options, certify_parser

    options = certify_options(certify_parser().parse_args(["model.pt", "--margin", "-0"]))
    assert options.margin == 0 and math.copysign(1.0, options.margin) == 1.0
    text = claim_text(NeuralBarrier(get_system("double_integrator"), hidden=(2,)), options.margin)
    assert "h_theta(x) >= 0;" in text and not re.search(r"-0(?![.\d])", text), text
    for flag in ("--disturbance", "--margin"):
        value = getattr(certify_parser().parse_args(["m.pt", flag, "-0.0"]), flag[2:])
        assert math.copysign(1.0, value) == 1.0


def test_pcbf_train_reads_minus_zero_as_zero_and_refuses_a_seed_beyond_64_bits():
    from pcbf_verify.app.train_cmd import build_parser

    args = build_parser().parse_args(["double_integrator", "-o", "m.pt", "--margin", "-0", "--eps-lb", "-0.0"])
    assert math.copysign(1.0, args.margin) == 1.0 and math.copysign(1.0, args.eps_lb) == 1.0
    assert build_parser().parse_args(["double_integrator", "-o", "m.pt", "--seed", str(2**64 - 1)]).seed == 2**64 - 1
    with pytest.raises(InputError, match="--seed"):
        build_parser().parse_args(["double_integrator", "-o", "m.pt", "--seed", str(2**64)])


def test_quiet_certify_of_an_overflowing_network_prints_nothing_on_stderr(tmp_path):
    # Output weights x 1e100: IPOPT and the counterexample polish meet inf; the run still ends with a
    # verdict, and under --quiet stderr stays empty (no RuntimeWarning, no CasADi warning).
    payload = torch.load(EXAMPLE, weights_only=True)
    payload["state_dict"] = {k: v.clone() for k, v in payload["state_dict"].items()}
    payload["state_dict"]["layers.2.weight"] *= 1e100
    model = saved(tmp_path, payload)
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(TREE) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    run = subprocess.run(
        [sys.executable, "-c", "from pcbf_verify.app.certify_cmd import certify_main; raise SystemExit(certify_main())",
         str(model), "--quiet", "--grid", "50", "--starts", "2", "--proof-seconds", "5", "--no-closed-loop",
         "--out", str(tmp_path / "report")],
        capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path,
    )
    assert run.returncode in (0, 1, 3, 5), run.stderr[-2000:]
    assert run.stderr == "", run.stderr[-2000:]
    assert run.stdout == ""


# --- pcbf-train's lines reach a log file as they are written --------------------------------------


def _read_behind(path: Path) -> str:
    """What another process reading the log would see now."""
    with open(path) as handle:
        return handle.read()


def test_loop_round_lines_are_flushed_to_stdout(tmp_path, monkeypatch):
    from pcbf_verify.app import loop as pipeline

    log = tmp_path / "train.log"
    with open(log, "w", buffering=1 << 20) as handle:  # block-buffered, like stdout redirected to a file
        monkeypatch.setattr(sys, "stdout", handle)
        pipeline._say(True, "  round 0: area 1.000")
        assert "round 0: area 1.000" in _read_behind(log)
        pipeline._say(False, "  not shown")
        assert "not shown" not in _read_behind(log)


def test_train_cli_lines_are_flushed(tmp_path, monkeypatch):
    from pcbf_verify.app import loop as pipeline
    from pcbf_verify.app import train_cmd as train_cli

    class Result:
        certified = False

        def summary_line(self):
            return "pcbf-train: SUMMARY"

    seen = {}

    def fake_loop(system, config, loop, output, resume=False, verbose=True, **kwargs):
        pipeline._say(verbose, "  round 0: area 1.000")
        seen["after round"] = _read_behind(log)
        return Result()

    monkeypatch.setattr(train_cli, "run_loop", fake_loop)
    log = tmp_path / "train.log"
    threads = torch.get_num_threads()  # run() sets torch's threads for training; this process keeps its own
    with open(log, "w", buffering=1 << 20) as handle:
        monkeypatch.setattr(sys, "stdout", handle)
        try:
            code = train_cli.run(["double_integrator", "--rounds", "1", "-o", str(tmp_path / "m.pt")])
        finally:
            torch.set_num_threads(threads)
        assert code == 1
        assert "round 0: area 1.000" in seen["after round"]
        assert _read_behind(log).splitlines()[-1] == "pcbf-train: SUMMARY"


def test_pcbf_train_round_lines_appear_in_the_log_while_it_runs(tmp_path):
    log = tmp_path / "train.log"
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(TREE) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    code = "from pcbf_verify.app.train_cmd import main; raise SystemExit(main())"
    argv = [sys.executable, "-c", code, "double_integrator", "--iterations", "30", "--rounds", "2",
            "-o", str(tmp_path / "m.pt")]
    with open(log, "w") as out:
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.PIPE, env=env, cwd=tmp_path)
        try:
            deadline = time.monotonic() + 600
            while "round 0:" not in _read_behind(log) and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.1)
            running = proc.poll() is None
            seen = _read_behind(log)
        finally:
            _, err = proc.communicate(timeout=600)
    assert proc.returncode in (0, 1), err.decode()[-2000:]
    assert "round 0:" in seen and running, f"the first round's line was not in the log while training ran: {seen!r}"
    assert "round 1:" in _read_behind(log)


# --- the wider audit of the model file ---------------------------------------------------------------


def _set(path_keys, value):
    def mutate(p):
        target = p
        for key in path_keys[:-1]:
            target = target[key]
        target[path_keys[-1]] = value

    return mutate


def _cycle(p):
    loop: list = []
    loop.append(loop)
    p["history"]["cycle"] = loop


def _deep(p):
    value: object = 1.0
    for _ in range(200):
        value = [value]
    p["history"]["deep"] = value


AUDIT = {
    # exact types: bools, strings and huge ints are not numbers; lists of bools are not lists of ints
    "center huge int": (_set(("normalization", "center", 0), 10**400), "fit in 64 bits"),
    "periodic as ints": (_set(("architecture", "periodic"), [0, 0]), "architecture.periodic must be a list"),
    "in_features True": (_set(("architecture", "in_features"), True), "architecture.in_features"),
    "in_features 2.0": (_set(("architecture", "in_features"), 2.0), "architecture.in_features"),
    "activation list": (_set(("architecture", "activation"), ["tanh"]), "architecture.activation"),
    "activation dict": (_set(("architecture", "activation"), {"tanh": 1}), "architecture.activation"),
    "features wrong": (_set(("architecture", "features"), ["a", "b"]), "architecture.features"),
    "features tensor": (_set(("architecture", "features"), torch.zeros(2)), "architecture.features"),
    "format tensor": (_set(("format",), torch.zeros(3)), "wrong format tag"),
    "fingerprint upper": (lambda p: p["system"].__setitem__("fingerprint", p["system"]["fingerprint"].upper()),
                          "64 lowercase hex digits"),
    "params str": (_set(("system", "params", "sharpness"), "20"), "system.params"),
    "params tensor": (_set(("system", "params", "sharpness"), torch.tensor(20.0)), "system.params"),
    "ref with newline": (_set(("system", "ref"), "double_integrator\n"), "system.ref"),
    # unknown keys inside a section (top-level extras are allowed and ignored)
    "unknown alpha key": (_set(("alpha", "beta"), 1.0), "unknown key"),
    "unknown architecture key": (_set(("architecture", "dropout"), 0.5), "unknown key"),
    "non-str key": (_set(("history", 3), [1.0]), "not a string"),
    # tensors: layout, device, size, dtype
    "sparse weights": (lambda p: p["state_dict"].__setitem__("layers.0.weight",
                                                             p["state_dict"]["layers.0.weight"].to_sparse()), "sparse"),
    "meta weights": (_set(("state_dict", "layers.0.bias"), torch.zeros(6, dtype=torch.float64, device="meta")),
                     "device 'meta'"),
    "stride-0 bomb": (_set(("history", "bomb"), torch.zeros(1, dtype=torch.float64).expand(10**10)), "elements"),
    "complex extra tensor": (_set(("hard_set",), torch.zeros(2, dtype=torch.complex128)), "complex128"),
    "normalization off the box": (_set(("normalization", "scale"), [1e-300, 6.0]), "half-width"),
    # structure: cycles, sharing, depth, non-plain objects
    "cycle": (_cycle, "more than once"),
    "shared section": (lambda p: p.__setitem__("history", p["training"]), "more than once"),
    "deep nesting": (_deep, "levels deep"),
    "torch.Size": (_set(("training", "shape"), torch.Size([2, 3])), "Size"),
    "complex number": (_set(("training", "lr"), complex(1, 2)), "complex"),
    "set": (_set(("training", "tags"), {1, 2}), "set"),
    "long string": (_set(("training", "note"), "x" * 200_001), "characters"),
}


@pytest.mark.parametrize("case", sorted(AUDIT))
def test_audit_each_bad_field_is_one_line(tmp_path, payload, case):
    mutate, pattern = AUDIT[case]
    mutate(payload)
    refused(saved(tmp_path, payload), pattern)


def test_a_claimed_10_9_parameter_network_is_refused_before_allocation(tmp_path, payload):
    # 64 layers of 4096 with every key present and of the right shape, each a stride-0 view of one stored
    # number: ~1.07e9 parameters (8.6 GB) claimed by a file of a few kB.  Loaded in a child process whose
    # address space is capped at 3 GB: refused with one line, without allocating the network.
    payload["architecture"]["hidden"] = [4096] * 64
    sizes = [2, *[4096] * 64, 1]
    payload["state_dict"] = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        payload["state_dict"][f"layers.{i}.weight"] = torch.zeros(1, dtype=torch.float64).expand(b, a)
        payload["state_dict"][f"layers.{i}.bias"] = torch.zeros(1, dtype=torch.float64).expand(b)
    path = saved(tmp_path, payload)
    assert path.stat().st_size < 1 << 20
    code = (
        "import resource, sys\n"
        "resource.setrlimit(resource.RLIMIT_AS, (3 << 30, resource.getrlimit(resource.RLIMIT_AS)[1]))\n"
        "from pcbf_verify.checkpoint import load_model\n"
        "from pcbf_verify.errors import InputError\n"
        "try:\n    load_model(sys.argv[1])\nexcept InputError as exc:\n    print('REFUSED', exc)\nelse:\n    print('LOADED')\n"
    )
    env = {**os.environ, "PYTHONPATH": str(TREE) + os.pathsep + os.environ.get("PYTHONPATH", ""), "OMP_NUM_THREADS": "1"}
    run = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, env=env, timeout=300)
    assert run.stdout.startswith("REFUSED") and "overlapping strides" in run.stdout, run.stdout + run.stderr[-1500:]


def test_the_parameter_limit_applies_to_real_weights(tmp_path, payload, monkeypatch):
    from pcbf_verify import checkpoint

    monkeypatch.setattr(checkpoint, "MAX_PARAMETERS", 50)  # the (6, 5) network has 18 + 35 + 6 = 59
    refused(saved(tmp_path, payload), "the architecture has 59 parameters (at most 50)")


def test_unknown_top_level_keys_are_ignored(tmp_path, payload):
    payload["notes"] = {"by": "another tool", "values": [1, 2.5, None, True]}
    assert load_model(saved(tmp_path, payload)).payload["notes"]["by"] == "another tool"


def _rewrite_pickle(path: Path, new_pickle: bytes) -> None:
    src = zipfile.ZipFile(io.BytesIO(path.read_bytes()))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            dst.writestr(info.filename, new_pickle if info.filename.endswith("data.pkl") else data)
    path.write_bytes(out.getvalue())


def test_nesting_deeper_than_torch_save_can_write_is_one_line(tmp_path, payload):
    # Pickle opcodes build 10^5 nested lists without recursion; the loader must not recurse either.
    payload["history"]["deep"] = "DEEP_MARKER"
    path = saved(tmp_path, payload)
    with zipfile.ZipFile(path) as archive:
        pkl = archive.read(next(n for n in archive.namelist() if n.endswith("data.pkl")))
    i = pkl.index(b"DEEP_MARKER")
    depth = 100_000
    _rewrite_pickle(path, pkl[: i - 5] + b"]" * depth + b"a" * (depth - 1) + pkl[i + len(b"DEEP_MARKER"):])
    refused(path, "levels deep")


def test_compressed_or_legacy_archives_are_one_line(tmp_path, payload):
    path = saved(tmp_path, payload)
    src = zipfile.ZipFile(io.BytesIO(path.read_bytes()))
    packed = tmp_path / "deflated.pt"
    with zipfile.ZipFile(packed, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info.filename))
    refused(packed, "compressed")
    legacy = tmp_path / "legacy.pt"
    torch.save(payload, legacy, _use_new_zipfile_serialization=False)
    refused(legacy, "not a zip archive")
