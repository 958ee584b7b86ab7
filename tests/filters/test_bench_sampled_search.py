"""benchmarks/bench_sampled_search.py: both rules of the sampled-data filter on the flights' states."""

import json
from pathlib import Path

import pytest

from benchmarks.bench_sampled_search import main
from pcbf_verify.errors import InputError

REPORTS = Path(__file__).resolve().parents[2] / "reports"


def test_the_search_benchmark_counts_both_rules_on_the_committed_quadrotor(tmp_path):
    assert main(["--model", str(REPORTS / "quadrotor" / "model.pt"), "--flights", "2", "--out", str(tmp_path)]) == 0
    row = json.loads((tmp_path / "sampled_search.json").read_text())["rows"][0]
    assert row["states_in_C"] > 0
    # The search runs the same QPs first and starts from every vertex: it never loses an input the old rule found.
    assert row["found_by_old_rule_only"] == 0
    assert row["search_none_found"] == row["old_rule_none_found"] - row["found_by_search_only"]
    if row["median_score_neither_old"] is not None:
        assert row["median_score_neither_search"] >= row["median_score_neither_old"]
    assert "| states of C |" in (tmp_path / "sampled_search.md").read_text()


def test_the_search_benchmark_refuses_another_system(tmp_path):
    with pytest.raises(InputError, match="12-state quadrotor"):
        main(["--model", str(REPORTS / "double_integrator" / "model.pt"), "--out", str(tmp_path)])
