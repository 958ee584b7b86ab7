"""``pcbf-certify MODEL``: load a model file, certify it, write the report and exit with the verdict's code.

Exit codes follow linters: 0 certified, 1 refuted, 2 usage or input error, 3 inconclusive,
5 vacuous (the claim holds but C is empty, below --min-volume or misses the system's required states; 0 with
--allow-vacuous).
Every error a user can act on is one line on stderr (``pcbf-certify: error: ...``), no
traceback, and no report folder is left behind.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

from certify import run as certify_run  # a module reference: tests stand in for certify_barrier
from certify.certificate import dumps_certificate
from certify.certification import MAX_GRID, MAX_SAMPLES, MAX_STARTS  # the budgets CertifyOptions refuses past
from certify.ci_summary import append_summary, check_summary_path
from certify.cluster import open_session
from certify.distributed import cluster_checks
from certify.loop_record import loop_summary, training_events
from certify.report import check_out_dir, report_certificate, write_report
from certify.required import vacuous_reason
from certify.run import Certification, CertifyOptions
from certify.statistical import MIN_SAMPLES, pac_epsilon, samples_for
from pcbf_verify.app.cluster_args import add_cluster_arguments, cluster_spec
from pcbf_verify.app.common import (
    ArgumentParser,
    add_kernel_arguments,
    float_in,
    int_at_least,
    kernel_from_args,
    one_line,
    run_guarded,
)
from pcbf_verify.app.progress import Progress
from pcbf_verify.checkpoint import load_model
from pcbf_verify.errors import InputError
from pcbf_verify.filters import flight
from pcbf_verify.filters.study import closed_loop_plot, closed_loop_study
from pcbf_verify.terminal import show_progress

CERTIFY_EPILOG = """\
exit codes:
  0  certified (level sound; or statistical with --accept statistical)
  1  refuted: a re-checked counterexample x* with h_theta(x*) >= 0 and c(x*) < margin
  2  usage or input error (bad arguments, unreadable or invalid model file, unknown system)
  3  inconclusive: nothing refuted, nothing proved within the budget
  4  internal error (a bug in pcbf-verify, printed with its traceback; not a verdict)
  5  vacuous: the claim holds (level sound or statistical) but C = {h_theta >= 0} is empty, not shown
     non-empty (no re-checked point with h_theta >= 0 was found), its estimated volume is below
     --min-volume, or it is not shown to contain the system's required states; nothing is protected.
     --allow-vacuous turns it into 0 (the verdict still says vacuous)
  130 interrupted

The exit code follows the nominal claim only: the robust claim of --disturbance has its own status
(check "robust", key "robust" in certificate.json), and the closed-loop section is simulation evidence.
The report folder holds certificate.json, appendix.md, appendix.tex, junit.xml and figures/;
it is written atomically and only replaces an earlier report folder.
Progress bars go to stderr, off when stderr is not a terminal or CI is set.
"""


def certify_parser() -> ArgumentParser:
    """Return the argument parser of pcbf-certify."""
    p = ArgumentParser(
        prog="pcbf-certify",
        description="Certify a learned barrier h_theta = h - MLP^2: for all x in X with h_theta(x) >= 0, "
        "c(x) = max_v grad h_theta . (f + g v) + alpha(h_theta) >= margin, and h_theta < 0 on the boundary of X.",
        epilog=CERTIFY_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("model", metavar="MODEL", help="model file written by pcbf-train (model.pt)")
    p.add_argument("--out", metavar="DIR", help="report folder (default: <model stem>-report beside the model)")
    p.add_argument("--margin", type=float_in(0.0), default=None, help="required margin m >= 0 (default 0; -0 reads as 0)")
    p.add_argument("--grid", type=int_at_least(2, MAX_GRID), default=None,
                   help=f"dense grid points per axis in 2-D (default 1000, at most {MAX_GRID}: GRID^2 points are held "
                   "in memory at once)")
    p.add_argument("--starts", type=int_at_least(0, MAX_STARTS), default=None,
                   help=f"IPOPT multi-starts (default 100, at most {MAX_STARTS})")
    p.add_argument("--proof-boxes", type=int_at_least(1), default=None,
                   help=f"box budget of the interval proof (default {CertifyOptions.proof_max_boxes}: it bounds the "
                   "memory, the time budget bounds the run)")
    p.add_argument("--proof-seconds", type=float_in(0.0, strict=True), default=None,
                   help="time budget of the interval proof in seconds (default 300, the learn-verify loop's)")
    p.add_argument("--accept", choices=["statistical"], default=None,
                   help="accept a statistical certificate when no sound proof is reached (exit 0, level statistical)")
    p.add_argument("--samples", type=int_at_least(1, MAX_SAMPLES), default=None,  # the floor (1000): with the options
                   help="samples N of C for the statistical check (default 100000, or what --epsilon needs; at least "
                   f"1000: fewer give a bound ln(1/beta)/N that says nothing; at most {MAX_SAMPLES})")
    p.add_argument("--beta", type=float_in(0.0, strict=True), default=None,
                   help="confidence parameter of the statistical bound, 0 < beta < 1 (default 1e-6)")
    p.add_argument("--epsilon", metavar="E", type=float_in(0.0, strict=True), default=None,
                   help="the statistical bound asked for, 0 < E < 1: P(violation) <= E with confidence 1 - beta; "
                   "derives N = ceil(ln(1/beta)/E) (at least 1000); with --samples, N must reach it")
    p.add_argument("--min-volume", metavar="F", type=float_in(0.0), default=None,
                   help="the verdict is vacuous (exit 5) unless vol(C) >= F vol(X), 0 <= F < 1 (a fraction of the "
                   "state box; default 0: C must be shown non-empty by a re-checked point with h_theta >= 0)")
    p.add_argument("--allow-vacuous", action="store_true",
                   help="exit 0 instead of 5 on a vacuous verdict (the certificate still says vacuous)")
    p.add_argument("--seed", type=int_at_least(0), default=None, help="random seed (default 0)")
    p.add_argument("--system", metavar="REF", default=None,
                   help="trust and import the user system package.module:function that the model file refers to")
    p.add_argument("--disturbance", metavar="D", type=float_in(0.0), default=None,
                   help="also prove the robust claim for disturbances with |grad h_theta . d| <= D: c > 0 on "
                   "{h_theta >= -D/gamma} and the edge rule there (own status; the verdict is unchanged)")
    p.add_argument("--closed-loop", action=argparse.BooleanOptionalAction, default=None,
                   help="simulate the certified barrier under the CBF-QP, the predictive filter and unfiltered "
                   "inputs and add the closed-loop section (default: on for certified 2-D models)")
    add_kernel_arguments(p)
    add_cluster_arguments(p, "the grid chunks, the proof subtrees, the statistical samples and its IPOPT starts")
    p.add_argument("--json", action="store_true", help="print the certificate JSON on stdout (and nothing else)")
    p.add_argument("--quiet", action="store_true", help="no progress bars and no summary line")
    p.add_argument("--summary", metavar="FILE", default=None,
                   help="append a short Markdown summary (verdict, exit code, coverage, checks) to FILE, e.g. "
                   "$GITHUB_STEP_SUMMARY")
    return p


def certify_options(args: argparse.Namespace):
    """Return CertifyOptions from parsed arguments; flags left out keep the library defaults."""
    if args.beta is not None and not args.beta < 1:
        raise InputError(f"--beta must be below 1, got {args.beta}")
    if args.epsilon is not None and not args.epsilon < 1:
        raise InputError(f"--epsilon must be below 1, got {args.epsilon}")
    if args.samples is not None and args.samples < 1000:  # certify.statistical.MIN_SAMPLES, without its imports here
        raise InputError(f"--samples must be at least 1000, got {args.samples}: fewer give a PAC bound ln(1/beta)/N "
                         "that says (almost) nothing")
    if args.min_volume is not None and not args.min_volume < 1:
        raise InputError(f"--min-volume is a fraction of vol(X) below 1, got {args.min_volume}")
    given = {
        "margin": args.margin,
        "grid": args.grid,
        "starts": args.starts,
        "proof_max_boxes": args.proof_boxes,
        "proof_max_seconds": args.proof_seconds,
        "statistical_samples": args.samples,
        "beta": args.beta,
        "seed": args.seed,
        "disturbance": args.disturbance,
    }
    kwargs: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    kwargs["accept_statistical"] = args.accept == "statistical"
    kwargs["allow_vacuous"] = bool(args.allow_vacuous)
    if args.min_volume is not None:
        kwargs["min_volume"] = args.min_volume
    if args.epsilon is not None:
        beta = args.beta if args.beta is not None else CertifyOptions.beta
        need = samples_for(args.epsilon, beta)
        if args.samples is not None and args.samples < need:
            raise InputError(f"--samples {args.samples} gives eps = ln(1/beta)/N = {pac_epsilon(args.samples, beta):.4g} "
                             f"> --epsilon {args.epsilon:g} at beta {beta:g}: at least {need} samples are needed")
        if need > MAX_SAMPLES:
            raise InputError(f"--epsilon {args.epsilon:g} at beta {beta:g} needs N = {need:.3g} samples, more than the "
                             f"{MAX_SAMPLES} this command draws: ask for a larger --epsilon")
        kwargs["epsilon"] = args.epsilon
        kwargs["statistical_samples"] = args.samples if args.samples is not None else max(need, MIN_SAMPLES)
    options = CertifyOptions(**kwargs)
    options.validate()  # every option error is one line before the long run, not after it
    return options


def file_sha256(path: Path) -> str:
    """Return the hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def training_summary(training: dict, history: dict) -> dict:
    """Return a small JSON-able summary: scalar training settings and the last value of each history series."""
    config = {str(k): v for k, v in (training or {}).items() if isinstance(v, (str, int, float, bool)) or v is None}
    final: dict[str, float] = {}
    for key, series in (history or {}).items():
        if isinstance(series, (list, tuple)) and series and isinstance(series[-1], (int, float)) and not isinstance(series[-1], bool):
            value = float(series[-1])
            if math.isfinite(value):
                final[str(key)] = value
    # What training and the loop adapted (the grown margin, the lr after restarts), beside what was configured.
    raw = (training or {}).get("adapted")
    adapted = {str(k): float(v) for k, v in raw.items() if isinstance(v, (int, float)) and not isinstance(v, bool)
               and math.isfinite(v)} if isinstance(raw, dict) else {}
    summary = {"config": config, "final": final, "records": max((len(v) for v in (history or {}).values()
                                                                  if isinstance(v, (list, tuple))), default=0)}
    return {**summary, "adapted": adapted} if adapted else summary


def model_info_for(loaded, path: Path) -> dict:
    """Return the model_info handed to certify_barrier: path, sha256, architecture, training summary.

    The learn-verify loop's rounds (files written by ``pcbf-train --rounds``) go into the
    training summary as ``loop``: certify_barrier passes ``training`` through to the certificate.
    """
    payload = loaded.payload
    training = training_summary(loaded.training, loaded.history)
    loop = loop_summary(payload.get("loop"))
    if loop is not None:
        training["loop"] = loop
    events = training_events(loaded.history)
    if events:
        training["events"] = events  # C collapsing or shrinking during training, and what was done about it
    return {
        "path": str(path),
        "sha256": file_sha256(path),
        "kind": "neural",
        "architecture": dict(payload.get("architecture", {})),
        "training": training,
    }


def default_out_dir(model_path: Path) -> Path:
    """Return ``<model stem>-report`` beside the model file."""
    return model_path.with_name(f"{model_path.stem}-report")


def summary_line(cert: dict, seconds: float) -> str:
    """Return the one-line summary: verdict, level, counterexamples, coverage and leak where known, wall time."""
    head = cert["verdict"] + (f" (level {cert['level']})" if cert.get("level") else "")
    parts = [f"pcbf-certify: {head}"]
    if cert["verdict"] == "vacuous":
        allowed = " (exit 0: --allow-vacuous)" if cert.get("exit_code") == 0 else ""
        parts.append(f"the claim holds but protects nothing{allowed}: {vacuous_reason(cert)}")
    cex = cert.get("counterexamples") or []
    if cex:
        parts.append(f"{len(cex)} counterexample(s), worst c = {min(c['c'] for c in cex):.3g}")
    cov = cert.get("coverage") or {}
    if cov.get("coverage") is not None:
        leak = f" (leak {cov['leak']:.3g})" if cov.get("leak") is not None else ""
        which = " (HJ)" if (cov.get("ground_truth") or {}).get("source") == "hj" else ""
        parts.append(f"C covers {100 * cov['coverage']:.1f}% of the viability kernel{which}{leak}")
    robust = cert.get("robust")
    if robust:
        parts.append(f"robust claim (D = {robust['disturbance']:g}, set h_theta >= {robust['level']:.4g}): {robust['status']}")
    loop = cert.get("closed_loop")
    if loop and loop.get("passed") is not None:
        parts.append("closed loop: " + ("no CBF-QP trajectory left C" if loop["passed"] else "a CBF-QP trajectory LEFT C"))
    parts.append(f"{seconds:.1f} s")
    return ", ".join(parts)


def _certify(argv: list[str] | None) -> int:
    started = time.perf_counter()
    try:
        args = certify_parser().parse_args(argv)
    except SystemExit as exc:  # --help: argparse printed it and wants to exit 0
        return int(exc.code or 0)
    model_path = Path(args.model)
    # Everything that can be checked before the long run is checked first: no work is wasted on a bad flag.
    for flag, value in (("MODEL", args.model), ("--out", args.out), ("--kernel-cache", args.kernel_cache)):
        if value is not None and not value.strip():  # an unset shell variable: never "the default" or the cwd
            raise InputError(f"{flag} is an empty path")
    if not model_path.name or model_path.name == "..":
        raise InputError(f"{model_path}: not a model file (a folder); give the path of the model file")
    out_dir = Path(args.out) if args.out is not None else default_out_dir(model_path)
    check_out_dir(out_dir)
    if args.summary is not None:
        check_summary_path(args.summary)
        # Appending Markdown to the model file changes the bytes its sha256 names; inside the report
        # folder it would be replaced by the report, or corrupt the certificate the report just wrote.
        summary = Path(args.summary).resolve()
        if summary == model_path.resolve():
            raise InputError(f"--summary {args.summary}: is the model file; choose a file of its own")
        if summary.is_relative_to(out_dir.resolve()):
            raise InputError(f"--summary {args.summary}: is inside the report folder {out_dir}; choose a file outside it")
    invocation = {"argv": ["pcbf-certify", *(sys.argv[1:] if argv is None else argv)]}

    with warnings.catch_warnings():
        # torch warns about foreign pickle protocols before refusing them; the refusal is the one line we print.
        warnings.simplefilter("ignore")
        try:
            loaded = load_model(model_path, system=args.system)
        except InputError:
            raise
        except Exception as exc:  # a model file is untrusted input: whatever slips past validation is still one line
            raise InputError(f"{model_path}: not a valid pcbf-verify model file ({type(exc).__name__}: {exc})") from None
    if args.system is not None and loaded.system.reference != args.system:
        raise InputError(f"--system {args.system}: the model file refers to system '{loaded.system.reference}', "
                         "and --system only names the user system the model refers to")
    info = model_info_for(loaded, model_path)
    options = certify_options(args)
    options.kernel = kernel_from_args(args, loaded.system, "pcbf-certify", quiet=args.quiet)

    spec = cluster_spec(args)  # a malformed address or --workers 0 fails here, before the long run
    progress = Progress(show_progress(args.quiet))
    try:
        with open_session(spec) as session:  # an unreachable scheduler is one line and exit 2
            checks = cluster_checks(session, nlp_starts=options.starts)
            certification = certify_run.certify_barrier(loaded.barrier, options, model_info=info, progress=progress,
                                                        checks_used=checks)
    finally:
        progress.close()
    attach_closed_loop(certification, args.closed_loop, quiet=args.quiet, seed=options.seed)
    try:
        cert_path = write_report(certification, out_dir, barrier=loaded.barrier, history=loaded.history,
                                 invocation=invocation)
    except OSError as exc:
        raise InputError(f"cannot write the report folder {out_dir}: {exc.strerror or exc}") from None

    cert = report_certificate(certification, invocation)
    if args.json:
        sys.stdout.write(dumps_certificate(cert))
        sys.stdout.flush()
    if args.summary is not None:
        try:
            append_summary(args.summary, cert, time.perf_counter() - started)
        except OSError as exc:  # the report is written and the verdict stands: say so, keep the verdict's exit code
            print(f"pcbf-certify: warning: cannot append the summary to {args.summary}: {exc.strerror or exc}",
                  file=sys.stderr)
    if not args.quiet:
        line = summary_line(cert, time.perf_counter() - started) + f"; report in {cert_path}"
        print(line, file=sys.stderr if args.json else sys.stdout)
    return int(cert["exit_code"])


def attach_closed_loop(certification, wanted: bool | None, quiet: bool = False, seed: int = 0) -> bool:
    """Run the closed-loop study into ``certification`` when wanted; return whether it ran.

    Default: for a certified 2-D model the study of pcbf_verify.filters.study, for the 12-state quadrotor the
    slides' obstacle flight (pcbf_verify.filters.flight).
    """
    if not isinstance(certification, Certification):  # only a real run carries (and serializes) the section
        return False
    system = certification.barrier.system
    flies = flight.applies(system)
    if wanted is False or (wanted is None and system.n != 2 and not flies):
        return False
    if certification.verdict != "certified":
        if wanted and not quiet:
            print(f"pcbf-certify: note: no closed-loop section: the verdict is {certification.verdict}, and a "
                  "simulation of an uncertified barrier would show nothing the certificate could stand on", file=sys.stderr)
        return False
    try:
        if flies:
            certification.closed_loop, runs = flight.flight_study(certification.barrier, seed=seed)
            certification.closed_loop_plot = flight.flight_plot(runs, certification.closed_loop)
        else:
            certification.closed_loop, runs = closed_loop_study(certification.barrier, seed=seed)
            certification.closed_loop_plot = closed_loop_plot(runs, certification.barrier)
        certification.closed_loop_runs = runs
    except InputError as exc:  # e.g. a certified but empty C: nothing to simulate, and the certificate still stands
        if not quiet:
            print(f"pcbf-certify: note: no closed-loop section: {one_line(str(exc))}", file=sys.stderr)
        return False
    except Exception as exc:  # the simulation is evidence beside the proof: its failure must not cost the certificate
        print(f"pcbf-certify: warning: the closed-loop study failed ({one_line(f'{type(exc).__name__}: {exc}')[:300]}); "
              "the report has no closed-loop section", file=sys.stderr)
        return False
    certification.timings["closed_loop"] = float(certification.closed_loop["seconds"])
    return True


def certify_main(argv: list[str] | None = None) -> int:
    """Run ``pcbf-certify`` with ``argv`` (default sys.argv[1:]) and return its exit code."""
    return run_guarded("pcbf-certify", lambda: _certify(argv))
