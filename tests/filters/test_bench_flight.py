"""benchmarks/bench_flight.py: the flight study on a model file, its verdict stated beside the numbers."""

import json
import shutil
from pathlib import Path

from benchmarks.bench_flight import main, verdict_of

QUICK = Path(__file__).resolve().parents[2] / "benchmarks" / "models" / "quadrotor_quick.pt"


def test_the_flight_benchmark_writes_its_table_figure_and_the_models_verdict(tmp_path):
    report = tmp_path / "report"
    report.mkdir()
    model = report / "model.pt"
    shutil.copy(QUICK, model)
    assert verdict_of(model) == "not checked here"
    (report / "certificate.json").write_text(json.dumps({"verdict": "refuted", "level": None}))
    assert verdict_of(model) == "refuted"
    out = tmp_path / "results"
    assert main(["--model", str(model), "--starts", "2", "--out", str(out)]) == 0
    rows = json.loads((out / "flight.json").read_text())["rows"]
    assert [r["filter"] for r in rows] == ["cbf_qp", "unfiltered"]
    assert all(r["trajectories"] == 2 and 0 <= r["collisions"] <= 2 and r["verdict"] == "refuted" for r in rows)
    assert 0 <= rows[0]["start_region_in_C"] <= 1 and rows[0]["samples_of_S"] > 0
    text = (out / "flight.md").read_text()
    assert "**refuted**" in text and "not that it is safe" in text and (out / "flight.png").stat().st_size > 10_000
