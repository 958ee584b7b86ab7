"""SOS barriers against the PCBF: certified (sound) coverage of the analytic kernel, leak, SDP size and time.

For each system and degree: ``pcbf-train SYSTEM --method sos --degree d --rounds R`` in process
(pcbf_verify.app.sos_loop.run_sos: synthesis, then the loop's checks and the containment proof pick the
barrier), then the written model file is certified exactly as ``pcbf-certify`` does (certify_barrier with
the default options; the closed-loop study is left out of the timing).  Degrees grow from 2 while the
certified coverage still grows by at least ``--min-gain`` points and the synthesis took less than
``--max-synthesis`` seconds.  The PCBF's numbers are read from the committed reports (reports/*/certificate.json),
not rerun.

    .venv/bin/python -m benchmarks.bench_sos --degrees 2 4 6 8 10
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from benchmarks.machine import machine, machine_line
from certify.run import CertifyOptions, certify_barrier
from learner.sos import SOSConfig
from pcbf_verify.app.common import ArgumentParser, int_at_least, run_guarded
from pcbf_verify.app.sos_loop import run_sos
from pcbf_verify.checkpoint import atomic_write_text, load_model
from pcbf_verify.errors import InputError
from pcbf_verify.systems import get_system

ROOT = Path(__file__).resolve().parents[1]
SYSTEMS = ("double_integrator", "inverted_pendulum")


def pcbf_row(name: str) -> dict:
    cert = json.loads((ROOT / "reports" / name / "certificate.json").read_text())
    training = (cert["model"].get("training") or {}).get("config") or {}
    return {"system": name, "method": "PCBF (committed report)", "verdict": cert["verdict"], "level": cert["level"],
            "coverage": cert["coverage"]["coverage"], "leak": cert["coverage"]["leak"],
            "area_C": cert["coverage"]["area_C"], "architecture": cert["model"]["architecture"],
            "train_seconds": training.get("seconds"), "certify_seconds": cert["timings"]["total"]}


def sos_row(name: str, degree: int, rounds: int, folder: Path) -> dict:
    system = get_system(name)
    path = folder / f"{name}_d{degree}.pt"
    t0 = time.perf_counter()
    loop = run_sos(system, SOSConfig(degree=degree), path, rounds=rounds, verbose=False)
    train_seconds = time.perf_counter() - t0
    barrier = load_model(path).barrier
    t1 = time.perf_counter()
    cert = certify_barrier(barrier, CertifyOptions())
    certify_seconds = time.perf_counter() - t1
    grid = cert.check("grid").figures
    fig = loop.synthesis.figures
    return {"system": name, "method": f"SOS degree {degree}", "degree": degree, "verdict": cert.verdict,
            "level": cert.level, "coverage": grid.get("coverage"), "leak": grid.get("leak"), "area_C": grid.get("area_C"),
            "loop_certified": loop.certified, "tries": len(loop.tries), "terms": int(len(barrier.coefficients)),
            "sdp": {k: fig[k] for k in ("psd_blocks", "largest_block", "scalar_unknowns", "equalities")},
            "alternation_rounds": fig["rounds"], "best_round": fig["best_round"], "inset": loop.tries[-1].inset if loop.tries else None,
            "solver_seconds": fig["solver_seconds"], "synthesis_seconds": fig["seconds"], "train_seconds": train_seconds,
            "certify_seconds": certify_seconds, "total_seconds": train_seconds + certify_seconds,
            "checks": {c.name: c.status for c in cert.checks}}


def _pct(v) -> str:
    return "–" if v is None else f"{100 * v:.2f} %"


def _s(v) -> str:
    return "–" if v is None else f"{v:.1f}"


def markdown(rows: list[dict], info: dict, command: str) -> str:
    lines = ["# SOS barriers against the PCBF", "", f"Machine: {machine_line(info)}.", "", f"Command: `{command}`", "",
             "Certified = the verdict of certify_barrier with pcbf-certify's default options (sound: interval proof of "
             "the condition, the edge rule and, for the polynomial, C inside {h >= 0}).  Coverage and leak: the "
             "1000² grid against the analytic kernel.  SDP size: the largest of the program's steps (PSD blocks, the "
             "largest Gram matrix, scalar unknowns, coefficient equalities).  PCBF rows: from reports/*/certificate.json "
             "(not rerun here; their training time is the model file's record).", "",
             "| system | method | verdict | coverage | leak | SDP: blocks / largest / unknowns / equalities | "
             "solver s | synthesis + loop s | certify s | total s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        verdict = f"{r['verdict']} ({r['level']})" if r["level"] else r["verdict"]
        if "sdp" in r:
            sdp = "{psd_blocks} / {largest_block} / {scalar_unknowns} / {equalities}".format(**r["sdp"])
            lines.append(f"| {r['system']} | {r['method']} | {verdict} | {_pct(r['coverage'])} | {r['leak']:.3g} | {sdp} | "
                         f"{_s(r['solver_seconds'])} | {_s(r['train_seconds'])} | {_s(r['certify_seconds'])} | "
                         f"{_s(r['total_seconds'])} |")
        else:
            total = None if r["train_seconds"] is None else r["train_seconds"] + r["certify_seconds"]
            lines.append(f"| {r['system']} | {r['method']} | {verdict} | {_pct(r['coverage'])} | {r['leak']:.3g} | – | – | "
                         f"{_s(r['train_seconds'])} | {_s(r['certify_seconds'])} | {_s(total)} |")
    return "\n".join(lines) + "\n"


def refresh_pcbf(out: Path) -> None:
    """Replace the PCBF rows of out/sos.json by the committed reports' numbers; rewrite sos.md (its tail is kept)."""
    saved = out / "sos.json"
    try:
        data = json.loads(saved.read_text())
        rows = [pcbf_row(r["system"]) if r["method"].startswith("PCBF") else r for r in data["rows"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"--refresh-pcbf: cannot read the rows of {saved} or a committed report ({exc!r})") from None
    data["rows"] = rows
    old = (out / "sos.md").read_text() if (out / "sos.md").exists() else ""
    tail = old[old.index("\n## "):] if "\n## " in old else ""
    text = markdown(rows, data["machine"], data["command"]).rstrip("\n") + "\n" + tail
    for path, body in ((saved, json.dumps(data, indent=1)), (out / "sos.md", text)):
        atomic_write_text(path, body)


def _degree(text: str) -> int:
    """An SOS degree as pcbf-train --method sos takes it: an even integer in 2..16 (learner.sos.SOSConfig)."""
    value = int_at_least(2, 16)(text)
    if value % 2:
        raise argparse.ArgumentTypeError(f"must be an even integer, got {value}")
    return value


def main(argv=None) -> None:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--systems", nargs="+", default=list(SYSTEMS))
    p.add_argument("--degrees", nargs="+", type=_degree, default=[2, 4, 6, 8, 10])
    p.add_argument("--rounds", type=int_at_least(0), default=4, help="tries of the SOS loop (pcbf-train --rounds)")
    p.add_argument("--min-gain", type=float, default=0.5, help="coverage points a higher degree must add to go on")
    p.add_argument("--max-synthesis", type=float, default=600.0, help="no higher degree after a synthesis this long")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    p.add_argument("--refresh-pcbf", action="store_true",
                   help="run nothing: re-read the PCBF rows of sos.json from the committed reports (after they were "
                        "regenerated) and rewrite sos.md, keeping its text below the table")
    args = p.parse_args(argv)
    if args.refresh_pcbf:
        return refresh_pcbf(Path(args.out))
    for name in args.systems:  # the PCBF's row is read from its committed report: refuse before any synthesis
        get_system(name)
        if not (ROOT / "reports" / name / "certificate.json").is_file():
            raise InputError(f"--systems {name}: no committed report reports/{name}/certificate.json to compare with")
    info = machine()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.systems:
            rows.append(pcbf_row(name))
            best = None
            for degree in args.degrees:
                row = sos_row(name, degree, args.rounds, Path(tmp))
                rows.append(row)
                print(json.dumps({k: row[k] for k in ("system", "method", "verdict", "level", "coverage", "total_seconds")}),
                      flush=True)
                cov = row["coverage"] if row["level"] == "sound" else None
                if cov is not None and best is not None and 100 * (cov - best) < args.min_gain:
                    break
                if row["synthesis_seconds"] > args.max_synthesis:
                    break
                best = cov if cov is not None and (best is None or cov > best) else best
    out = Path(args.out)
    command = "python -m benchmarks.bench_sos " + " ".join(argv if argv is not None else __import__("sys").argv[1:])
    (out / "sos.json").write_text(json.dumps({"machine": info, "command": command, "rows": rows}, indent=1))
    (out / "sos.md").write_text(markdown(rows, info, command.strip()))


if __name__ == "__main__":
    raise SystemExit(run_guarded("bench_sos", lambda: main() or 0))
