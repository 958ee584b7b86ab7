"""The Dask flags of pcbf-certify and pcbf-train: bad values are one line and exit 2, fast, with no report left."""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path

import pytest

from certify.cluster import open_session
from certify.distributed import cluster_checks
from pcbf_verify.app.certify_cmd import certify_main, certify_parser
from pcbf_verify.app.cluster_args import cluster_spec
from pcbf_verify.app.train_cmd import main as train_main
from pcbf_verify.checkpoint import load_model

MODEL = Path(__file__).resolve().parents[2] / "reports" / "double_integrator" / "model.pt"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one_line_exit_2(code: int, capsys, words: str) -> None:
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert len(err.splitlines()) == 1 and words in err, err


@pytest.mark.parametrize("flags, words", [
    (["--workers", "0"], "--workers: must be at least 1, got 0"),
    (["--workers", "two"], "--workers: must be an integer"),
    (["--scheduler", "localhost:8786"], "is not a scheduler address"),
    (["--scheduler", "tcp://127.0.0.1:70000"], "is not a scheduler address"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "not allowed with argument"),
])
def test_bad_dask_flags_of_pcbf_certify(flags, words, tmp_path, capsys):
    code = certify_main([str(MODEL), "--out", str(tmp_path / "r"), *flags])
    _one_line_exit_2(code, capsys, words)
    assert not (tmp_path / "r").exists()


def test_an_unreachable_scheduler_is_exit_2_within_seconds(tmp_path, capsys):
    pytest.importorskip("distributed")
    start = time.perf_counter()
    code = certify_main([str(MODEL), "--out", str(tmp_path / "r"), "--scheduler", f"tcp://127.0.0.1:{_free_port()}"])
    _one_line_exit_2(code, capsys, "cannot reach the Dask scheduler")
    assert time.perf_counter() - start < 20 and not (tmp_path / "r").exists()


@pytest.mark.parametrize("flags, words", [
    (["--workers", "0", "--rounds", "1"], "--workers: must be at least 1, got 0"),
    (["--workers", "2"], "apply to the learn-verify loop's checks: add --rounds N"),
    (["--scheduler", "tcp://x"], "is not a scheduler address"),
    (["--method", "sos", "--rounds", "1", "--workers", "2"], "not to --method sos"),
])
def test_bad_dask_flags_of_pcbf_train(flags, words, tmp_path, capsys):
    code = train_main(["double_integrator", "-o", str(tmp_path / "m.pt"), *flags])
    _one_line_exit_2(code, capsys, words)
    assert not (tmp_path / "m.pt").exists()


def test_no_dask_without_the_flags(monkeypatch):
    """The in-process checks of pcbf-certify (no flags) run with Dask unimportable."""
    for name in ("dask", "distributed", "dask.distributed"):
        monkeypatch.setitem(sys.modules, name, None)  # any import of them now raises ImportError
    assert cluster_spec(certify_parser().parse_args([str(MODEL)])) is None
    with open_session(None) as session:
        checks = cluster_checks(session, nlp_starts=4)
        result = checks.statistical(load_model(MODEL).barrier, samples=1000, seed=1)
    assert result.status == "passed" and result.figures["execution"]["where"] == "in-process"
    assert result.figures["nlp"]["starts"] == 4 and result.figures["boundary"]["samples"] == 1000
