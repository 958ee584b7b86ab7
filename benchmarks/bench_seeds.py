"""Five seeds per system: `pcbf-train SYSTEM --rounds R --seed S` with the defaults, certified or not, coverage, leak, time.

Runs the console script exactly as a user would (one process per run, defaults only; the
kernel flag only chooses what coverage is measured against: the closed form where the
system has one, else the Hamilton-Jacobi kernel, `--kernel hj`, read from the cache after
its first solve) and reads what the loop recorded in the model file it wrote: every
round's record (certified, coverage and leak on the loop's grid), the best certified
round, and the training history's collapse events.  Writes benchmarks/results/seeds.json
and seeds.md (--name: another file name); with --resume-from, runs already in the JSON are kept and not rerun.
--note FILE: a Markdown paragraph (which runs came from which code, how they were run) kept in the JSON and printed
under the tables, so a rerun that rewrites NAME.md keeps it (--note - removes it).

    .venv/bin/python -m benchmarks.bench_seeds                      # all four systems, seeds 0-4
    .venv/bin/python -m benchmarks.bench_seeds --systems dubins_car --seeds 0 1
    PYTHONPATH=. .venv/bin/python -m benchmarks.bench_seeds --name user_systems --seeds 0 1 2 \
        --systems examples.user_systems:van_der_pol examples.user_systems:triple_integrator
"""

from __future__ import annotations

import json
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from benchmarks.machine import machine, machine_line
from pcbf_verify.app.common import ArgumentParser, int_at_least, run_guarded
from pcbf_verify.app.train_cmd import SEED_MAX
from pcbf_verify.checkpoint import atomic_write_text
from pcbf_verify.errors import InputError

SYSTEMS = ["double_integrator", "inverted_pendulum", "pendulum_lqr", "dubins_car"]
ROUNDS = 15  # rounds until the first certificate (then growth rounds and scale checks): more cost only uncertified runs
ROOT = Path(__file__).resolve().parent.parent


def kernel_flag(system: str) -> list[str]:
    """What coverage is measured against: the closed form where there is one, else HJ."""
    from pcbf_verify.systems import get_system

    return [] if get_system(system).kernel is not None else ["--kernel", "hj"]


def run_one(system: str, seed: int, rounds: int, folder: Path, flags: tuple = ()) -> dict:
    """One `pcbf-train SYSTEM --rounds R --seed S -o ... [flags]` run and what its model file records."""
    model = folder / f"{system}-seed{seed}.pt"
    command = [str(ROOT / ".venv" / "bin" / "pcbf-train"), system, "--rounds", str(rounds), "--seed", str(seed),
               "-o", str(model), *kernel_flag(system), *flags]
    t0 = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
    seconds = time.perf_counter() - t0
    row = {"system": system, "seed": seed, "command": " ".join(command[1:]).replace(str(ROOT) + "/", ""),
           "flags": shlex.join(flags),
           "exit_code": proc.returncode, "seconds": round(seconds, 1),
           "summary": proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else proc.stderr.strip()[-300:]}
    return {**row, **model_record(model, proc.returncode)}


def model_record(model: Path, exit_code: int) -> dict:
    """What the loop recorded in the model file: the best certified round (else the last) and the first certificate."""
    if not model.exists():
        return {"certified": False, "error": "no model file written"}
    payload = torch.load(model, weights_only=True)
    loop = payload.get("loop", {})
    rounds_done = loop.get("rounds", [])
    certified = [r for r in rounds_done if r.get("certified")]
    best = max(certified, key=lambda r: r["area_C"]) if certified else (rounds_done[-1] if rounds_done else {})
    history = payload.get("history", {})
    training = payload.get("training", {})
    first = certified[0] if certified else {}
    return {
        "certified": bool(certified) and exit_code == 0,
        "level": "sound" if certified and exit_code == 0 else None,
        "rounds": sum(r.get("kind", "round") == "round" for r in rounds_done),
        "scale_checks": sum(r.get("kind", "round") != "round" for r in rounds_done),
        "certified_round": best.get("round") if certified else None,
        "certified_kind": best.get("kind") if certified else None,
        "coverage": best.get("coverage"),
        "leak": best.get("leak"),
        "area_C": best.get("area_C"),
        "proof": best.get("proof"),
        "proof_seconds": best.get("proof_seconds") if certified else None,
        "round_seconds": [round(r.get("seconds", 0.0), 1) for r in rounds_done],
        "collapses": history.get("collapses", []),
        "restarts": history.get("restarts", []),
        "adapted": training.get("adapted"),
        # the first certificate, before the growth rounds and the scale checks
        "first_certified_round": first.get("round"),
        "first_certified_coverage": first.get("coverage"),
    }


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    for system in dict.fromkeys(r["system"] for r in rows):
        mine = [r for r in rows if r["system"] == system]
        cov = [100 * r["coverage"] for r in mine if r.get("certified") and r.get("coverage") is not None]
        secs = [r["seconds"] for r in mine]
        out.append({
            "system": system,
            "runs": len(mine),
            "certified": sum(bool(r.get("certified")) for r in mine),
            "coverage_min": min(cov) if cov else None,
            "coverage_median": statistics.median(cov) if cov else None,
            "seconds_min": min(secs),
            "seconds_median": statistics.median(secs),
            "seconds_max": max(secs),
        })
    return out


def _pct(v) -> str:
    return "—" if v is None else f"{100 * v:.2f} %"


def table(info: dict, rows: list[dict], summary: list[dict], rounds: int, note: str | None = None) -> str:
    flags = sorted({r.get("flags", "") for r in rows})
    options = "defaults" if flags == [""] else "defaults and " + ", ".join(f"`{f}`" if f else "none" for f in flags)
    lines = [
        f"# {len({r['seed'] for r in rows})} seeds per system: `pcbf-train SYSTEM --rounds R --seed S`, {options}",
        "",
        f"Machine: {machine_line(info)}. One torch thread per run, runs one after another; the machine was shared",
        "with other jobs, so the times are inflated and vary with the load. Written by `benchmarks/bench_seeds.py`.",
        f"R = {rounds}. Coverage and leak (the volume of `C` outside `K`, in state units) are the loop's own",
        "(400² grid in 2-D, 100³ in 3-D) for the certified network, else for the last round; the kernel is the closed",
        "form where the system has one, else the HJ kernel (`--kernel hj`, 41³ grid, see docs/training.md for how it",
        "was computed and its convergence).",
        "",
        "| system | seed | verdict | first certificate | certified in | coverage | leak vol(C \\ K) | rounds | time | proof "
        "| collapses / restarts |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        verdict = "certified (sound)" if r.get("certified") else f"not certified (exit {r.get('exit_code')})"
        where = "—"
        if r.get("certified"):
            where = f"round {r['certified_round']}" + (f" ({r['certified_kind']})" if r.get("certified_kind") != "round" else "")
        events = f"{len(r.get('collapses') or [])} / {len(r.get('restarts') or [])}"
        leak = "—" if r.get("leak") is None else f"{r['leak']:.3f}"
        proof = "—" if r.get("proof_seconds") is None else f"{r['proof_seconds']:.1f} s"
        first = "—" if r.get("first_certified_round") is None else \
            f"round {r['first_certified_round']}, {_pct(r.get('first_certified_coverage'))}"
        lines.append(f"| {r['system']} | {r['seed']} | {verdict} | {first} | {where} | {_pct(r.get('coverage'))} | {leak} "
                     f"| {r.get('rounds', '—')} | {r['seconds']:.0f} s | {proof} | {events} |")
    lines += ["", "| system | certified | coverage min | coverage median | time min / median / max |", "|---|---|---|---|---|"]
    for s in summary:
        cmin = "—" if s["coverage_min"] is None else f"{s['coverage_min']:.2f} %"
        cmed = "—" if s["coverage_median"] is None else f"{s['coverage_median']:.2f} %"
        lines.append(f"| {s['system']} | {s['certified']}/{s['runs']} | {cmin} | {cmed} "
                     f"| {s['seconds_min']:.0f} / {s['seconds_median']:.0f} / {s['seconds_max']:.0f} s |")
    if note:
        lines += ["", note.strip()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--systems", nargs="+", default=SYSTEMS)
    p.add_argument("--seeds", nargs="+", type=int_at_least(0, SEED_MAX), default=[0, 1, 2, 3, 4])
    p.add_argument("--rounds", type=int_at_least(0), default=ROUNDS)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    p.add_argument("--models", default="/tmp/pcbf-bench-seeds", help="folder for the model files (not committed)")
    p.add_argument("--resume-from", action="store_true", help="keep the runs already in NAME.json")
    p.add_argument("--name", default="seeds", type=_file_stem,
                   help="the results' file name: NAME.json and NAME.md in --out (default seeds)")
    p.add_argument("--note", default=None, metavar="FILE",
                   help="Markdown printed under the tables and kept in NAME.json for later reruns ('-': remove it)")
    p.add_argument("--only-write", action="store_true", help="run nothing: rewrite NAME.md from NAME.json (and --note)")
    p.add_argument("--train-flags", default="", metavar="FLAGS",
                   help="more pcbf-train options for every run, one quoted string (default: none, the defaults)")
    args = p.parse_args(argv)
    flags = tuple(shlex.split(args.train_flags))
    folder = Path(args.models)
    folder.mkdir(parents=True, exist_ok=True)
    out = Path(args.out)
    info = machine()
    rows: list[dict] = []
    saved = out / f"{args.name}.json"
    note = None
    if saved.exists():
        try:
            previous = json.loads(saved.read_text())
            note = previous.get("note")
            if args.resume_from or args.only_write:
                rows = previous["rows"]
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise InputError(f"cannot read the runs of {saved} ({exc!r})") from None
    elif args.only_write:
        raise InputError(f"--only-write: there is no {saved} to rewrite")
    if args.note == "-":
        note = None
    elif args.note is not None:
        try:
            note = Path(args.note).read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"--note: cannot read {args.note} ({exc!r})") from None
    if args.only_write:
        _write(out, previous.get("machine", info), rows, previous.get("rounds", args.rounds), args.name, note)
        return 0
    done = {(r["system"], r["seed"]) for r in rows}
    for system in args.systems:
        for seed in args.seeds:
            if (system, seed) in done:
                continue
            row = run_one(system, seed, args.rounds, folder, flags)
            rows.append(row)
            print(json.dumps({k: row[k] for k in ("system", "seed", "certified", "coverage", "leak", "seconds")}),
                  file=sys.stderr, flush=True)
            _write(out, info, rows, args.rounds, args.name, note)
    _write(out, info, rows, args.rounds, args.name, note)
    return 0


def _file_stem(text: str) -> str:
    if not text or not all(c.isalnum() or c in "_-" for c in text):
        raise ValueError(f"not a file name of letters, digits, '_' or '-': {text!r}")
    return text


def _write(out: Path, info: dict, rows: list[dict], rounds: int, name: str = "seeds", note: str | None = None) -> None:
    order = {s: i for i, s in enumerate([*SYSTEMS, *dict.fromkeys(r["system"] for r in rows)])}
    rows = sorted(rows, key=lambda r: (order[r["system"]], r["seed"]))
    summary = summarize(rows)
    data = {"machine": info, "rounds": rounds, "rows": rows, "summary": summary}
    if note:
        data["note"] = note
    for path, text in ((out / f"{name}.json", json.dumps(data, indent=2)),
                       (out / f"{name}.md", table(info, rows, summary, rounds, note))):
        atomic_write_text(path, text)


if __name__ == "__main__":
    raise SystemExit(run_guarded("bench_seeds", main))
