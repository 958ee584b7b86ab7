"""benchmarks/bench_seeds: the hand-written note under the tables lives in the JSON, so rewriting the Markdown keeps it."""

import json

import pytest

from benchmarks import bench_seeds
from pcbf_verify.errors import InputError

ROW = {"system": "double_integrator", "seed": 0, "certified": True, "certified_round": 2, "certified_kind": "round",
       "coverage": 0.9735, "leak": 0.0, "rounds": 3, "seconds": 61.0, "proof_seconds": 2.0, "exit_code": 0,
       "collapses": [], "restarts": [], "first_certified_round": 1, "first_certified_coverage": 0.97}


def _results(tmp_path, note=None):
    info = {"cpu": "test", "cores": 2, "python": "3.11", "load_average_1min_at_start": 0.5}
    bench_seeds._write(tmp_path, info, [ROW], 15, "seeds", note)
    return json.loads((tmp_path / "seeds.json").read_text()), (tmp_path / "seeds.md").read_text()


def test_the_note_is_kept_in_the_json_and_printed_under_the_tables(tmp_path):
    data, md = _results(tmp_path, "These rows ran with *today's* code.\n")
    assert data["note"].startswith("These rows")
    assert md.rstrip().endswith("These rows ran with *today's* code.")
    assert "| double_integrator | 1/1 | 97.35 % |" in md


def test_only_write_rewrites_the_markdown_with_the_stored_note_and_a_new_one_replaces_it(tmp_path):
    _results(tmp_path, "first note")
    (tmp_path / "seeds.md").write_text("stale")
    assert bench_seeds.main(["--only-write", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "seeds.md").read_text().rstrip().endswith("first note")
    other = tmp_path / "note.md"
    other.write_text("second note")
    assert bench_seeds.main(["--only-write", "--out", str(tmp_path), "--note", str(other)]) == 0
    assert json.loads((tmp_path / "seeds.json").read_text())["note"] == "second note"
    assert bench_seeds.main(["--only-write", "--out", str(tmp_path), "--note", "-"]) == 0
    assert "note" not in json.loads((tmp_path / "seeds.json").read_text())
    assert "second note" not in (tmp_path / "seeds.md").read_text()
    assert json.loads((tmp_path / "seeds.json").read_text())["rows"] == [ROW]


def test_only_write_without_results_or_with_an_unreadable_note_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no .*seeds.json"):
        bench_seeds.main(["--only-write", "--out", str(tmp_path)])
    _results(tmp_path)
    with pytest.raises(InputError, match="--note: cannot read"):
        bench_seeds.main(["--only-write", "--out", str(tmp_path), "--note", str(tmp_path / "missing.md")])


def test_runs_with_more_flags_say_so_in_the_title_and_pass_them_to_pcbf_train(tmp_path, monkeypatch):
    info = {"cpu": "test", "cores": 2, "python": "3.11", "load_average_1min_at_start": 0.5}
    bench_seeds._write(tmp_path, info, [ROW], 15)
    assert "--seed S`, defaults\n" in (tmp_path / "seeds.md").read_text()
    bench_seeds._write(tmp_path, info, [{**ROW, "flags": "--attack-points 512"}], 15)
    assert "--seed S`, defaults and `--attack-points 512`\n" in (tmp_path / "seeds.md").read_text()
    seen = []

    def fake_run(command, **kwargs):
        seen.append(command)
        raise SystemExit(0)  # stop before any training: only the command line is checked

    monkeypatch.setattr(bench_seeds.subprocess, "run", fake_run)
    with pytest.raises(SystemExit):
        bench_seeds.main(["--systems", "double_integrator", "--seeds", "0", "--out", str(tmp_path / "o"),
                          "--models", str(tmp_path / "m"), "--train-flags", "--attack-points 512 --quiet"])
    assert seen[0][-3:] == ["--attack-points", "512", "--quiet"]
