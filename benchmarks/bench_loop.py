"""Learn-verify loop benchmark: method x sampling on the 2-D kernel systems, then the full certification.

For each run: certified or not (level sound), coverage vol(C∩K)/vol(K) and leak on a 1000 x 1000
grid, rounds, loop wall time; then `certify_barrier` with the defaults of `pcbf-certify`
(1000 x 1000 grid, 100 IPOPT starts, interval proof) with every check's wall time and throughput.

Run: python benchmarks/bench_loop.py [--systems ...] [--methods ...] [--samplings ...] [--out benchmarks/results]
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.bench_train import grid_quality  # noqa: E402
from benchmarks.machine import benchmark_parser, machine, machine_line, write_results  # noqa: E402
from certify.run import CertifyOptions, certify_barrier  # noqa: E402
from learner.train import TrainConfig  # noqa: E402
from pcbf_verify import get_system  # noqa: E402
from pcbf_verify.app.common import int_at_least, run_guarded  # noqa: E402
from pcbf_verify.app.loop import LoopConfig, run_loop  # noqa: E402
from pcbf_verify.errors import InputError  # noqa: E402


def certification_row(barrier) -> dict:
    start = time.perf_counter()
    cert = certify_barrier(barrier, CertifyOptions())
    total = time.perf_counter() - start
    row = {"verdict": cert.verdict, "level": cert.level, "certify_seconds": total}
    for check in cert.checks:
        row[f"{check.name}_seconds"] = check.seconds
        if check.name == "grid":
            row["grid_points_per_second"] = check.figures.get("points", 0) / max(check.seconds, 1e-9)
        if check.name == "nlp":
            row["nlp_starts"] = check.figures.get("starts")
            row["nlp_failed"] = check.figures.get("failed_solves")
        if check.name == "proof":
            row["proof_boxes"] = check.figures.get("boxes_evaluated")
            row["proof_boxes_per_second"] = check.figures.get("boxes_per_second")
            row["proof_c_lower_bound"] = check.figures.get("c_lower_bound")
    return row


def run(systems, methods, samplings, rounds: int, volume_domain: str = "S") -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in systems:
            system = get_system(name)
            for method in methods:
                for sampling in samplings:
                    out = Path(tmp) / f"{name}-{method}-{sampling}.pt"
                    start = time.perf_counter()
                    result = run_loop(system, TrainConfig(method=method, sampling=sampling, volume_domain=volume_domain), LoopConfig(rounds=rounds), out, verbose=False)
                    seconds = time.perf_counter() - start
                    held = [r for r in result.rounds if r.certified]
                    row = {
                        "system": name, "method": method, "sampling": sampling, "volume_domain": volume_domain, "loop_certified": result.certified,
                        # Train/fine-tune rounds only; the output-scale checks after a certificate are counted apart.
                        "rounds": sum(r.kind == "round" for r in result.rounds), "scale_checks": sum(r.kind != "round" for r in result.rounds),
                        "held": max(held, key=lambda r: r.area_C).kind if held else None,
                        "loop_seconds": seconds, **grid_quality(result.barrier),
                    }
                    row.update(certification_row(result.barrier))
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    return rows


def markdown(rows: list[dict], info: dict) -> str:
    lines = [
        "# Learn-verify loop and certification benchmark",
        "",
        f"Machine: {machine_line(info)}. Command: `python benchmarks/bench_loop.py`. Defaults of `pcbf-train --rounds 6` "
        "and of `pcbf-certify`; seed 0; one torch thread. Coverage and leak on a 1000 x 1000 grid against the analytic kernel. "
        "Rounds: train/fine-tune rounds; held: the certified network in the file (round as trained, or its output scaled by s).",
        "",
        "| system | method | sampling | loop: certified (sound) | rounds | held | loop s | coverage | leak | pcbf-certify verdict | certify s | grid s (points/s) | nlp s (100 starts) | proof s (boxes) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        verdict = r["verdict"] + (f" ({r['level']})" if r.get("level") else "")
        proof = f"{r.get('proof_seconds', float('nan')):.1f} ({r.get('proof_boxes', 'n/a')})" if "proof_seconds" in r else "not run"
        lines.append(
            f"| {r['system']} | {r['method']} | {r['sampling']} | {'yes' if r['loop_certified'] else 'no'} | {r['rounds']} | {r.get('held') or '-'} | "
            f"{r['loop_seconds']:.1f} | {100 * r['coverage']:.2f}% | {100 * r['leak']:.3f}% | {verdict} | {r['certify_seconds']:.1f} | "
            f"{r['grid_seconds']:.1f} ({r['grid_points_per_second']:.3g}) | {r.get('nlp_seconds', float('nan')):.1f} | {proof} |"
        )
    lines += ["", *claims(rows)]
    return "\n".join(lines) + "\n"


def claims(rows: list[dict]) -> list[str]:
    """Return the source's two claims checked against the rows, one bullet per system that has the runs."""
    def find(system, method, sampling):
        return next((r for r in rows if (r["system"], r["method"], r["sampling"]) == (system, method, sampling)), None)

    def state(r):
        return f"{'certified' if r['loop_certified'] else 'not certified'}, {100 * r['coverage']:.2f}% in {r['loop_seconds']:.0f} s"

    out = ["## The source's claims, measured here", ""]
    for system in dict.fromkeys(r["system"] for r in rows):
        p, lin = find(system, "pareto", "inside"), find(system, "linear", "inside")
        if p and lin:
            holds = p["loop_certified"] and (not lin["loop_certified"] or p["coverage"] > lin["coverage"])
            out.append(f"- {system}, Pareto certifies a larger set than the linear combination: **{'holds' if holds else 'does not hold'}** "
                       f"(pareto {state(p)}, {p['rounds']} rounds; linear {state(lin)}, {lin['rounds']} rounds).")
        for method in ("pareto", "linear"):
            i, b = find(system, method, "inside"), find(system, method, "boundary")
            if i and b:
                holds = i["loop_certified"] and i["loop_seconds"] < b["loop_seconds"] and (not b["loop_certified"] or i["coverage"] >= b["coverage"])
                out.append(f"- {system}, {method}: inside sampling is faster than boundary sampling at no loss of quality: "
                           f"**{'holds' if holds else 'does not hold'}** (inside {state(i)}; boundary {state(b)}; "
                           f"{b['loop_seconds'] / i['loop_seconds']:.1f}x the time).")
    return out


def main(argv=None) -> int:
    p = benchmark_parser(__doc__, str(ROOT / "benchmarks" / "results"))
    p.add_argument("--rounds", type=int_at_least(1), default=6)
    p.add_argument("--volume-domain", choices=["S", "C"], default="S", help="where L_vol is sampled")
    p.add_argument("--from-json", default=None, help="rewrite the Markdown from an earlier run's JSON instead of running")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.from_json:
        try:
            saved = json.loads(Path(args.from_json).read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"--from-json {args.from_json}: cannot read it ({exc})") from None
        if not (isinstance(saved, dict) and isinstance(saved.get("machine"), dict) and isinstance(saved.get("rows"), list)):
            raise InputError(f"--from-json {args.from_json}: not a loop.json of this benchmark (machine and rows)")
        write_results(args.out, "loop", saved["machine"], saved["rows"], markdown(saved["rows"], saved["machine"]))
        return 0
    info = machine()
    rows = run(args.systems, args.methods, args.samplings, args.rounds, args.volume_domain)
    write_results(args.out, "loop", info, rows, markdown(rows, info))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_guarded("bench_loop", main))
