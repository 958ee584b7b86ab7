"""Session 10 hostile-input audit of the command lines: each bad input is one line on stderr and exit code 2.

Every test here failed before its fix: a traceback (exit 4), a wrong exit code (0, 1, 3, or SystemExit's own),
a model file written that no command can load, a hang, or a file of the user's changed.  The long-running or
dangerous forms (a hang, 100000 worker processes) are tested where they are refused (the parser, or before
the solve), so that without the fix the test fails at once instead of hanging.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

import pcbf_verify.groundtruth.__main__ as groundtruth_cli
from learner.sampling import sample_safe_set
from pcbf_verify import NeuralBarrier, get_system, save_model
from pcbf_verify.app import train_cmd
from pcbf_verify.app.certify_cmd import certify_main, certify_options, certify_parser
from pcbf_verify.errors import InputError
from pcbf_verify.groundtruth import hj
from tests.helpers import not_a_scheduler

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "reports" / "double_integrator" / "model.pt"
TINY = ["--iterations", "2", "--samples", "32", "--hidden", "4", "--quiet"]
FAST = ["--grid", "40", "--starts", "2", "--proof-boxes", "300", "--proof-seconds", "2", "--no-closed-loop", "--quiet"]
MODULE = "hostile_session10_systems"

SYSTEMS = textwrap.dedent(
    """
    import dataclasses
    import sys

    import casadi as ca
    import numpy as np

    from pcbf_verify.systems import ControlAffineSystem, InputPolytope, box_constraints, soft_min


    def cart(**over):
        x = ca.SX.sym("x", 2)
        kw = dict(name="cart", x=x, f=ca.vertcat(x[1], -0.5 * x[1]), g=ca.vertcat(0, 1),
                  h=soft_min(box_constraints(x, [-2, -1.5], [2, 1.5], [0, 1]), 20.0),
                  state_lo=(-2.5, -1.9), state_hi=(2.5, 1.9), inputs=InputPolytope.box([-1.0], [1.0]),
                  state_names=("p", "v"), input_names=("u",))
        kw.update(over)
        return ControlAffineSystem(**kw)


    def exits():
        sys.exit(3)


    def nan_drift():
        s = cart()
        return dataclasses.replace(s, f=ca.vertcat(s.x[1], float("nan") * s.x[1]))


    def inf_gain():
        return cart(g=ca.vertcat(0, float("inf")))


    def foreign_params():
        return cart(params={"friction": 0.5})  # an argument this function does not take


    def object_param(k=None):
        return cart(params={"k": object()})


    def empty_safe_set():
        s = cart()
        return dataclasses.replace(s, h=-1 - s.x[0] ** 2)


    def no_name():
        return cart(name="")


    def numbered_states():
        return cart(state_names=(1, 2))


    def short_safe_box():
        return cart(safe_box=((-2.0,), (2.0,)))


    def nan_kernel_area():
        return cart(kernel=lambda z: np.ones(len(z), dtype=bool), kernel_area=float("nan"))


    def endless_box():
        return cart(state_lo=(-1e308, -1.9), state_hi=(1e308, 1.9))


    def no_states():
        x = ca.SX.sym("x", 0)
        return ControlAffineSystem(name="s", x=x, f=ca.SX(0, 1), g=ca.SX(0, 1), h=ca.SX(1, 1), state_lo=(),
                                   state_hi=(), inputs=InputPolytope.box([-1.0], [1.0]), state_names=(),
                                   input_names=("u",))


    def _broken(z):
        raise RuntimeError("my indicator broke")


    def raising_kernel():
        return cart(kernel=_broken, kernel_area=1.0)


    def raising_true_safe():
        return cart(true_safe=_broken)


    def misshapen_true_safe():
        return cart(true_safe=lambda z: np.ones(3, dtype=bool))
    """
)


@pytest.fixture(scope="module")
def systems(tmp_path_factory):
    """The module above, importable as hostile_session10_systems (and one that calls sys.exit on import)."""
    folder = tmp_path_factory.mktemp("hostile_systems")
    (folder / f"{MODULE}.py").write_text(SYSTEMS)
    (folder / "hostile_session10_exit_on_import.py").write_text("import sys\nsys.exit(3)\n")
    sys.path.insert(0, str(folder))
    try:
        yield importlib.import_module(MODULE)
    finally:
        sys.path.remove(str(folder))
        for name in (MODULE, "hostile_session10_exit_on_import"):
            sys.modules.pop(name, None)


def one_error_line(capsys, prog: str) -> str:
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), err
    assert "Traceback" not in err
    return lines[0]


def train(argv, capsys) -> tuple[int, str]:
    code = train_cmd.main(argv)
    return code, one_error_line(capsys, "pcbf-train") if code == 2 else capsys.readouterr().err


# --- user systems (docs/systems.md): refused when built, with one line ---------------------------------------


@pytest.mark.parametrize(
    "function, pattern",
    [
        ("exits", "it called sys.exit(3)"),  # was: SystemExit(3) ended the command with exit code 3
        ("nan_drift", "f is not finite"),  # was: exit 0 and a model file of NaN weights the loader refuses
        ("inf_gain", "g is not finite"),
        ("foreign_params", "that its function does not take"),  # was: exit 0, and a file no command can load
        ("object_param", "params['k'] is object"),  # was: exit 0, a pickle the loader refuses as foreign
        ("empty_safe_set", "no sample of S"),  # was: exit 4, ValueError deep in the trainer
        ("no_name", "name must be a non-empty string"),  # was: exit 0, then a schema error (exit 4) in pcbf-certify
        ("numbered_states", "names must be non-empty strings"),  # was: exit 0, then a TypeError (exit 4)
        ("short_safe_box", "safe_box must be (lo, hi) with 2"),  # was: silently broadcast to both states
        ("nan_kernel_area", "kernel_area must be a finite number"),
        ("endless_box", "finite width"),  # was: exit 4 after the rejection sampler's budget
        ("no_states", "at least one symbol"),  # was: exit 4, a reshape error
    ],
)
def test_pcbf_train_refuses_an_ill_posed_user_system_in_one_line(
    systems, tmp_path, capsys, monkeypatch, function, pattern
):
    # The empty safe set is found after the trainer's whole sampling budget: a small one keeps this test fast.
    monkeypatch.setattr(train_cmd, "sample_safe_set", functools.partial(sample_safe_set, tries=3), raising=False)
    output = tmp_path / "m.pt"
    code, line = train([f"{MODULE}:{function}", "-o", str(output), *TINY], capsys)
    assert code == 2 and pattern in line, line
    assert not output.exists() and list(tmp_path.iterdir()) == []


def test_a_module_that_exits_on_import_is_one_line(systems, tmp_path, capsys):
    code, line = train(["hostile_session10_exit_on_import:anything", "-o", str(tmp_path / "m.pt"), *TINY], capsys)
    assert code == 2 and "it called sys.exit(3)" in line


@pytest.mark.parametrize(
    "function, pattern",
    [
        ("raising_kernel", "its kernel function raised RuntimeError: my indicator broke"),
        ("raising_true_safe", "its true_safe function raised RuntimeError"),
        ("misshapen_true_safe", "returned shape (3,)"),
    ],
)
def test_pcbf_certify_refuses_a_broken_indicator_before_the_run(systems, tmp_path, capsys, function, pattern):
    # was: the whole certification ran, then the coverage or the figures raised: exit 4 with a traceback
    system = getattr(systems, function)()  # built directly: get_system now refuses it
    object.__setattr__(system, "reference", f"{MODULE}:{function}")
    torch.manual_seed(0)
    save_model(tmp_path / "m.pt", NeuralBarrier(system, hidden=(4,)), {}, {})
    code = certify_main(
        [str(tmp_path / "m.pt"), "--system", f"{MODULE}:{function}", "--out", str(tmp_path / "r"), *FAST]
    )
    line = one_error_line(capsys, "pcbf-certify")
    assert code == 2 and pattern in line, line
    assert not (tmp_path / "r").exists()


def test_the_loader_rebuilds_what_get_system_accepts(systems):
    # The checks run on every get_system, so the loader (which calls it) refuses the same systems.
    with pytest.raises(InputError, match="f is not finite"):
        get_system(f"{MODULE}:nan_drift")
    assert get_system(f"{MODULE}:cart").n == 2


# --- pcbf-train: options ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "flags, pattern",
    [
        (["--hidden", ",".join(["2"] * 65)], "at most 64 layers"),  # was: exit 0, a file the loader refuses
        (["--hidden", "4096,4096"], "parameters"),  # was: exit 0 after training 16.8M parameters, unloadable
        (["--samples", "100000000000000"], "must be at most"),  # was: exit 4, MemoryError
        (["--iterations", "99999999999999999999"], "must be at most"),  # was: accepted, trained for ever
        (["--final-iterations", "99999999999999999999"], "must be at most"),
        (["--rounds", "99999999999999999999"], "must be at most"),
        (["--lambda-feas", "-1"], ">= 0"),  # was: exit 0, trained to maximize the violation
        (["--lambda-vol", "-1"], ">= 0"),
        (["--eps-ub", "-1"], ">= 0"),
        (["--rounds", "1", "--loop-seconds", "-1"], "> 0"),  # was: exit 1 with no model file written
        (["--rounds", "1", "--loop-seconds", "0"], "> 0"),
        (["--loop-seconds", "5"], "add --rounds N"),  # was: silently ignored
        (["--param", "sharpness=10", "--param", "sharpness=20"], "more than once"),  # was: the last one won
        (["--method", "sos", "--kernel", "hj"], "add --rounds N"),  # was: ignored (the neural path refuses it)
    ],
)
def test_pcbf_train_refuses_bad_options_before_training(tmp_path, capsys, flags, pattern):
    output = tmp_path / "m.pt"
    code, line = train(["double_integrator", "-o", str(output), *TINY, *flags], capsys)
    assert code == 2 and pattern in line, line
    assert not output.exists()


def test_a_diverged_training_writes_no_model_file(tmp_path, capsys):
    # was: exit 0 and a model file of NaN weights, refused by pcbf-certify ("non-finite weights")
    output = tmp_path / "m.pt"
    code, line = train(["double_integrator", "-o", str(output), *TINY, "--lr", "1e308"], capsys)
    assert code == 2 and "not written" in line and "not finite" in line, line
    assert list(tmp_path.iterdir()) == []


def test_save_model_refuses_what_the_loader_refuses(tmp_path):
    torch.manual_seed(0)
    barrier = NeuralBarrier(get_system("double_integrator"), hidden=(4,))
    with torch.no_grad():
        barrier.mlp.layers[0].weight[0, 0] = float("nan")
    with pytest.raises(InputError, match="not written"):
        save_model(tmp_path / "m.pt", barrier, {}, {})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("where", ["under_a_file", "proc"])
def test_pcbf_train_output_that_cannot_be_written_fails_before_training(tmp_path, capsys, monkeypatch, where):
    # was: exit 4 with a FileExistsError / FileNotFoundError traceback, after the whole training
    if where == "proc" and not Path("/proc/self").exists():
        pytest.skip("no /proc")
    (tmp_path / "afile").write_text("x")
    output = tmp_path / "afile" / "m.pt" if where == "under_a_file" else Path("/proc/hostile-session10.pt")
    monkeypatch.setattr(train_cmd, "Trainer", None)  # training must not even start
    code, line = train(["double_integrator", "-o", str(output), *TINY], capsys)
    assert code == 2 and output.name in line, line


def test_a_failed_write_of_the_model_file_is_one_line(tmp_path, capsys, monkeypatch):
    # was: exit 4 with the OSError's traceback (a full disk after training)
    def no_space(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(train_cmd, "save_model", no_space)
    code, line = train(["double_integrator", "-o", str(tmp_path / "m.pt"), *TINY], capsys)
    assert code == 2 and "No space left on device" in line


# --- pcbf-certify: options -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "flags, pattern",
    [
        (["--grid", "100000000"], "--grid: must be at most"),  # was: exit 3, the grid check "raised MemoryError"
        (["--starts", "10000000000000000000000"], "--starts: must be at most"),  # was: exit 3, nlp "raised"
        (["--samples", "99999999999999999999"], "--samples: must be at most"),  # was: a hang (in the statistical check)
        (["--epsilon", "1e-300"], "needs N = "),  # was: N = 1.4e301 samples, a hang
        (["--workers", "100000"], "--workers: must be at most"),  # was: a local cluster of 100000 processes
    ],
)
def test_pcbf_certify_refuses_budgets_no_run_can_spend(flags, pattern):
    with pytest.raises(InputError, match=pattern):
        certify_options(certify_parser().parse_args([str(MODEL), *flags]))


def test_a_kernel_grid_too_large_for_memory_is_one_line(tmp_path, capsys):
    # was: exit 4, MemoryError allocating 74.5 GiB
    code = certify_main([str(MODEL), "--kernel", "hj", "--kernel-grid", "100000", "--out", str(tmp_path / "r"), *FAST])
    assert code == 2 and "nodes, more than" in one_error_line(capsys, "pcbf-certify")


@pytest.mark.parametrize("which", ["model", "inside_out"])
def test_summary_may_not_be_the_model_file_or_inside_the_report(tmp_path, capsys, which):
    # was: the Markdown summary was appended to the model file (its sha256 changed) or into the report folder
    model = tmp_path / "m.pt"
    model.write_bytes(MODEL.read_bytes())
    digest = hashlib.sha256(model.read_bytes()).hexdigest()
    out = tmp_path / "report"
    summary = model if which == "model" else out / "summary.md"
    out.mkdir()
    code = certify_main([str(model), "--out", str(out), "--summary", str(summary), *FAST])
    line = one_error_line(capsys, "pcbf-certify")
    assert code == 2 and "--summary" in line
    assert hashlib.sha256(model.read_bytes()).hexdigest() == digest and list(out.iterdir()) == []


@pytest.mark.parametrize("protocol", ["tcp", "tls"])
def test_a_scheduler_address_that_is_not_a_dask_scheduler_is_one_line(tmp_path, protocol):
    # was: exit 4, MemoryError ("Unable to allocate 3.07 EiB": the HTTP reply read as a frame length) for tcp://,
    # TypeError (no TLS configuration) for tls://
    pytest.importorskip("distributed")
    server, port = not_a_scheduler()
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    try:
        run = subprocess.run(
            [
                sys.executable,
                "-c",
                "from pcbf_verify.app.certify_cmd import certify_main; raise SystemExit(certify_main())",
                str(MODEL),
                "--scheduler",
                f"{protocol}://127.0.0.1:{port}",
                "--out",
                str(tmp_path / "r"),
                "--quiet",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
            cwd=tmp_path,
        )
    finally:
        server.close()
    assert run.returncode == 2, run.stderr[-2000:]
    lines = run.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("pcbf-certify: error: cannot use the Dask scheduler"), run.stderr
    assert not (tmp_path / "r").exists()


# --- python -m pcbf_verify.groundtruth --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, pattern",
    [
        ([], "the following arguments are required: system"),  # was: the usage block (8 lines), via SystemExit
        (["double_integrator", "--resolution", "abc"], "invalid int value"),
        (["double_integrator", "--resolution", "1000000", "--no-cache"], "nodes, more than"),  # was: MemoryError
        (
            ["double_integrator", "--source", "analytic", "--resolution", "20", "--samples", "10000000"],
            "--samples 10000000 per axis",
        ),  # was: 10^14 points, a hang
        (
            ["double_integrator", "--resolution", "20", "--disturbance", "1e308", "--no-cache"],
            "time steps",
        ),  # was: hj.step at the CFL limit of an infinite speed, a hang
    ],
)
def test_groundtruth_errors_are_one_line_and_come_before_the_work(capsys, monkeypatch, argv, pattern):
    def never(*args, **kwargs):
        raise AssertionError("the long computation started: the input should have been refused before it")

    monkeypatch.setattr(groundtruth_cli, "coverage_and_leak", never)
    monkeypatch.setattr(hj, "_solve", never)
    assert groundtruth_cli.main(argv) == 2
    line = one_error_line(capsys, "python -m pcbf_verify.groundtruth")
    assert pattern in line, line


def test_a_reasonable_disturbance_is_still_solved():
    # The step estimate refuses only what would not end: D = 0.3 on a small grid solves as before.
    if not hj.hj_available():
        pytest.skip("optional extra 'hj' not installed")
    gt = hj.hj_ground_truth(get_system("double_integrator"), (24, 24), use_cache=False, disturbance=0.3)
    assert gt.info["disturbance"] == [0.3, 0.3] and gt.values.shape == (24, 24)


def test_dataclass_replace_keeps_the_checks():
    # A user system built by replacing fields of another runs the same checks (dataclasses.replace re-inits).
    system = get_system("double_integrator")
    with pytest.raises(ValueError, match="name must be"):
        dataclasses.replace(system, name="two\nlines")


class _ClosedPipe:
    """A stdout whose reader has gone (``python -m pcbf_verify.groundtruth ... | head -1``)."""

    def write(self, text):
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self):
        raise BrokenPipeError(32, "Broken pipe")


def test_groundtruth_into_a_closed_pipe_is_quiet(monkeypatch, capsys):
    # was: a BrokenPipeError traceback (pcbf-certify and pcbf-train already exit 141 without one)
    monkeypatch.setattr(sys, "stdout", _ClosedPipe())
    code = groundtruth_cli.main(["double_integrator", "--source", "analytic", "--resolution", "20", "--samples", "10"])
    assert code == 141 and "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv", [[""], ["/"], ["."], ["MODEL", "--out", ""], ["MODEL", "--kernel", "hj", "--kernel-cache", ""]]
)
def test_empty_or_folder_paths_are_one_line(tmp_path, capsys, monkeypatch, argv):
    # was: "" or "/" as MODEL raised ValueError in default_out_dir (exit 4); --out "" (an unset shell variable)
    # silently wrote the report beside the model, --kernel-cache "" the HJ cache into the current folder
    model = tmp_path / "m.pt"
    model.write_bytes(MODEL.read_bytes())
    monkeypatch.chdir(tmp_path)
    code = certify_main([str(model) if a == "MODEL" else a for a in argv] + FAST)
    assert code == 2 and "path" in one_error_line(capsys, "pcbf-certify")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pt"]


def test_pcbf_train_does_not_overwrite_a_file_that_is_not_a_model(tmp_path, capsys):
    # was: `pcbf-train double_integrator -o README.md` trained, then replaced the README with a model file
    notes = tmp_path / "README.md"
    notes.write_text("keep me\n")
    code, line = train(["double_integrator", "--iterations", "2", "-o", str(notes)], capsys)
    assert code == 2 and "is not a model file" in line and notes.read_text() == "keep me\n"
    # A model file there is overwritten (a second run to the same path), and so is an empty file.
    model = tmp_path / "m.pt"
    for _ in range(2):
        assert train_cmd.main(["double_integrator", "--iterations", "2", "--init-iterations", "0",
                               "--final-iterations", "0", "-o", str(model), "--quiet"]) == 0
    empty = tmp_path / "empty.pt"
    empty.touch()
    assert train_cmd.main(["double_integrator", "--iterations", "2", "--init-iterations", "0",
                           "--final-iterations", "0", "-o", str(empty), "--quiet"]) == 0
