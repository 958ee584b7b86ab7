"""The machine a benchmark ran on, recorded beside its numbers."""

from __future__ import annotations

import os
import platform


def machine() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_average_1min_at_start": round(load, 2),
    }


def num(v, spec: str) -> str:
    """``format(v, spec)`` for a table cell, or a dash where the figure does not exist (None)."""
    return "—" if v is None else format(v, spec)


def machine_line(info: dict) -> str:
    return f"{info['cpu']}, {info['cores']} cores, Python {info['python']}, load average {info['load_average_1min_at_start']} at start"


def benchmark_parser(doc: str, default_out: str):
    """The arguments every 2-D benchmark takes: systems, methods, samplings, output folder.

    Its errors are one line (pcbf_verify.app.common.ArgumentParser raises InputError: run the main under run_guarded).
    """
    from learner.config import METHODS, SAMPLINGS
    from pcbf_verify.app.common import ArgumentParser

    p = ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--systems", nargs="+", default=["double_integrator", "inverted_pendulum"])
    p.add_argument("--methods", nargs="+", choices=METHODS, default=["pareto", "linear"])
    p.add_argument("--samplings", nargs="+", choices=SAMPLINGS, default=["inside", "boundary"])
    p.add_argument("--out", default=default_out)
    return p


def write_results(out: str, stem: str, info: dict, rows: list, text: str) -> None:
    """benchmarks/results/<stem>.json (machine + rows) and <stem>.md, and the table on stdout."""
    import json
    from pathlib import Path

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{stem}.json").write_text(json.dumps({"machine": info, "rows": rows}, indent=2))
    (folder / f"{stem}.md").write_text(text)
    print(text)


def run_named_rows(doc: str, stem: str, rows: list, run_row, text_of, summary) -> None:
    """The main of a benchmark of named rows (name, system, options): ``--only NAME ...`` picks rows, ``--out`` the
    folder; each row's ``run_row(name, system, options)`` is printed by ``summary(row)`` as it ends, then written."""
    from pcbf_verify.app.common import ArgumentParser

    p = ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--only", nargs="+", default=None, help="row names to run (default: all)")
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args()
    info = machine()
    done = []
    for name, ref, options in rows:
        if args.only and name not in args.only:
            continue
        done.append(run_row(name, ref, options))
        print(f"{name}: {summary(done[-1])}", flush=True)
    write_results(args.out, stem, info, done, text_of(done, info))
