"""`pcbf-train SYSTEM -o model.pt`: train a PCBF, or run the learn-verify loop with --rounds."""

from __future__ import annotations

import argparse
import functools
import time
import zipfile
from pathlib import Path

import numpy as np
import torch

from certify.certification import CertifyOptions
from certify.cluster import open_session
from certify.distributed import cluster_checks
from learner.rate import default_gamma
from learner.sampling import sample_safe_set
from learner.sos import SOSConfig, SynthesisError
from learner.train import TrainConfig, Trainer
from pcbf_verify.app.cluster_args import add_cluster_arguments, cluster_spec
from pcbf_verify.app.common import (
    ArgumentParser,
    add_kernel_arguments,
    check_output_file,
    int_at_least,
    kernel_from_args,
    run_guarded,
)
from pcbf_verify.app.loop import LoopConfig, round_checks, run_loop
from pcbf_verify.app.progress import make_progress
from pcbf_verify.app.sos_loop import run_sos
from pcbf_verify.checkpoint import MAX_LAYERS, MAX_PARAMETERS, MAX_WIDTH, save_model
from pcbf_verify.errors import InputError
from pcbf_verify.ops.network import OUTPUTS, feature_count
from pcbf_verify.systems import CATALOG, get_system

EPILOG = """\
exit codes:
  0  trained (with --rounds: the loop ended with a sound certificate)
  1  with --rounds: the loop ended without a certificate (the best model is still written)
  2  usage or input error

output: with --rounds, one line per round of the loop, then a summary line, on stdout, each flushed
as it is written (a log file shows every round when it ends); progress bars go to stderr (only on a
terminal, not with CI set); --quiet keeps the summary line only.
"""


def _gamma(text: str) -> float | str:
    """--gamma: a number, or 'rate' (learner.rate.default_gamma)."""
    if text.strip().lower() == "rate":
        return "rate"
    try:
        return _finite_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected a finite number or 'rate', got {text!r}") from None


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return 0.0 if value == 0 else value  # -0 is 0: no "-0" in the model file, its training record or a report


MAX_TRAIN_SAMPLES = 1_000_000  # samples per step: 500x the default; far more only exhausts memory
MAX_ITERATIONS = 10_000_000  # steps of one phase: days even in 2-D; a longer count is a typo, not a plan
MAX_ROUNDS = 100_000  # learn-verify rounds
SEED_MAX = (1 << 64) - 1  # torch.manual_seed takes 64 bits; a larger seed would fail deep inside training


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"must be in 0..2^64-1, got {text}")
    return value


def _hidden(text: str) -> tuple[int, ...]:
    try:
        widths = tuple(int(w) for w in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--hidden takes widths like 32,32, got {text!r}") from None
    if not widths or any(w <= 0 or w > MAX_WIDTH for w in widths):
        raise argparse.ArgumentTypeError(f"--hidden widths must be in 1..{MAX_WIDTH}")
    if len(widths) > MAX_LAYERS:  # the model file's limit: a longer network would be trained, then refused by the loader
        raise argparse.ArgumentTypeError(f"--hidden takes at most {MAX_LAYERS} layers, got {len(widths)}")
    return widths


def _nonnegative_float(text: str) -> float:
    value = _finite_float(text)
    if value < 0:  # a negative weight or band turns the loss it scales around: never what training means
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    value = _finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _param(text: str) -> tuple[str, float]:
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"--param takes name=value, got {text!r}")
    return key, _finite_float(value)


def build_parser():
    _positive_int, _nonnegative_int = int_at_least(1, MAX_ITERATIONS), int_at_least(0, MAX_ITERATIONS)

    d = TrainConfig()
    p = ArgumentParser(
        prog="pcbf-train",
        description="Train a Pareto control barrier function (h_theta = h - MLP^2) for a system.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("system", help=f"catalog name ({', '.join(CATALOG)}) or package.module:function")
    p.add_argument("-o", "--output", required=True, help="model file to write")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE", help="system parameter (repeatable)")
    p.add_argument("--method", choices=["pareto", "linear", "sos"], default=d.method,
                   help="pareto or linear: a neural PCBF; sos: a polynomial barrier by SOS programming (polynomial f, g)")
    p.add_argument("--degree", type=_sos_degree, default=SOSConfig().degree, help="--method sos: degree of b (even)")
    p.add_argument("--sos-iterations", type=int_at_least(0, 1000), default=SOSConfig().iterations,
                   help="--method sos: alternation rounds at most (each solves two SDPs; in 6-D minutes each)")
    p.add_argument("--sampling", choices=["inside", "boundary"], default=d.sampling)
    p.add_argument("--volume-domain", choices=["S", "C"], default=d.volume_domain, help="where L_vol is sampled")
    p.add_argument("--seed", type=_seed, default=d.seed)
    p.add_argument("--iterations", type=_positive_int, default=d.iterations)
    p.add_argument("--init-iterations", type=_nonnegative_int, default=d.init_iterations)
    p.add_argument("--final-iterations", type=_nonnegative_int, default=d.final_iterations)
    p.add_argument("--samples", type=int_at_least(1, MAX_TRAIN_SAMPLES), default=d.samples,
                   help=f"samples of S per step (at most {MAX_TRAIN_SAMPLES})")
    p.add_argument("--hidden", type=_hidden, default=d.hidden)
    p.add_argument("--activation", choices=["tanh", "softplus", "silu"], default=d.activation)
    p.add_argument("--output-layer", choices=list(OUTPUTS), default=d.output,
                   help="the network's output layer: linear (plain, the default) or softplus (MLP > 0 everywhere)")
    p.add_argument("--gamma", type=_gamma, default=d.gamma,
                   help="alpha(s) = gamma s; 'rate': the system's rate of h, at least 1 (see docs/training.md)")
    p.add_argument("--margin", type=_finite_float, default=d.margin, help="training margin of the condition")
    p.add_argument("--lr", type=_finite_float, default=d.lr)
    p.add_argument("--exit-weight", type=_finite_float, default=d.exit_weight, help="weight of the term that pushes violating samples out of C")
    p.add_argument("--hard-exit-weight", type=_finite_float, default=d.hard_exit_weight,
                   help="the same at the loop's counterexamples (the hard set)")
    p.add_argument("--init-scale", type=_finite_float, default=d.init_scale, help="first-layer weights x this at initialization")
    p.add_argument("--output-bias", type=_finite_float, default=d.output_bias,
                   help="a linear output layer's bias at the start (MLP starts near it everywhere; docs/training.md)")
    p.add_argument("--eps-cap", type=_cap, default=d.eps_cap,
                   help="eps_ub grows at most to this times its first value ('none': unbounded)")
    p.add_argument("--lambda-feas", type=_nonnegative_float, default=d.lambda_feas)
    p.add_argument("--lambda-vol", type=_nonnegative_float, default=d.lambda_vol)
    p.add_argument("--input-homotopy", type=_finite_float, default=d.input_homotopy,
                   help="training sees U scaled by this about its centre at first, falling to 1 over the first half (1: off)")
    p.add_argument("--attack-points", type=int_at_least(0, MAX_TRAIN_SAMPLES), default=d.attack_points,
                   help="points of the violation search inside training (0: off; see docs/training.md)")
    p.add_argument("--beta", type=_finite_float, default=d.beta)
    p.add_argument("--eps-lb", type=_finite_float, default=d.eps_lb)
    p.add_argument("--eps-ub", type=_nonnegative_float, default=d.eps_ub)
    p.add_argument("--rounds", type=int_at_least(0, MAX_ROUNDS), default=0, help="learn-verify rounds (0: train only)")
    p.add_argument("--loop-seconds", type=_positive_float, default=None, help="time budget of the loop (with --rounds)")
    p.add_argument("--proof-boxes", type=int_at_least(1, 10**9), default=None,
                   help=f"box budget of each round's interval proof (default {LoopConfig.proof_max_boxes}, with --rounds; "
                   f"--method sos: {CertifyOptions.proof_max_boxes}, pcbf-certify's)")
    p.add_argument("--proof-seconds", type=_positive_float, default=None,
                   help=f"time backstop of each round's proof (default {LoopConfig.proof_max_seconds:g} s, with --rounds)")
    p.add_argument("--resume", action="store_true", help="continue the loop from the model file's last saved round")
    add_kernel_arguments(p)  # the loop's per-round coverage (--rounds)
    # Only the loop's checks are coarse tasks: training is one sequence of small gradient steps (no task to hand out).
    add_cluster_arguments(p, "the learn-verify loop's grid chunks, NLP starts and proof subtrees (with --rounds; training "
                          "itself stays in this process: its gradient steps are sequential)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no per-round lines")
    return p


def _proof_budget(args, defaults: dict | None = None) -> dict:
    """The LoopConfig fields that --proof-boxes and --proof-seconds set (none: ``defaults``, else the loop's)."""
    given = {"proof_max_boxes": args.proof_boxes, "proof_max_seconds": args.proof_seconds}
    return {**(defaults or {}), **{key: value for key, value in given.items() if value is not None}}


# --method sos checks one synthesized barrier per try, so each try's proof gets pcbf-certify's budget (its time,
# 300 s; the box cap bounds memory) rather than the neural loop's 100 000 boxes a round: a 6-state polynomial barrier
# takes millions of boxes (the committed planar quadrotor's: 12.8 million, 210 s).
SOS_PROOF_BUDGET = {"proof_max_boxes": CertifyOptions.proof_max_boxes,
                    "proof_max_seconds": CertifyOptions.proof_max_seconds}


def _sos_degree(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an even integer, got {text!r}") from None
    if value < 2 or value > 16 or value % 2:
        raise argparse.ArgumentTypeError(f"must be an even integer in 2..16, got {text}")
    return value


def _run_sos(args, system, output: Path) -> int:
    """pcbf-train --method sos: synthesize; with --rounds, the certifier's checks decide (exit 0 certified, 1 not)."""
    try:
        config = SOSConfig(degree=args.degree, iterations=args.sos_iterations,
                           gamma=default_gamma(system) if args.gamma == "rate" else args.gamma)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if args.resume:
        raise InputError("--resume applies to the neural learn-verify loop, not to --method sos")
    kernel = kernel_from_args(args, system, "pcbf-train", quiet=args.quiet) if args.rounds > 0 else None
    try:
        result = run_sos(system, config, output, rounds=args.rounds, seed=args.seed, kernel=kernel,
                         seconds=args.loop_seconds, verbose=not args.quiet,
                         loop=LoopConfig(**_proof_budget(args, SOS_PROOF_BUDGET)))
    except SynthesisError as exc:
        print(f"pcbf-train: {exc}", flush=True)
        return 1
    if args.rounds > 0:
        print(result.summary_line(), flush=True)
        return 0 if result.certified else 1
    fig = result.synthesis.figures
    frac = result.synthesis.history["fraction_of_S"]
    print(f"pcbf-train: {system.name} sos degree {config.degree}: {fig['rounds']} alternation rounds in "
          f"{result.seconds:.1f} s (solver {fig['solver_seconds']:.1f} s, largest Gram block {fig['largest_block']}), "
          f"{{b >= 0}} holds {100 * (frac[fig['best_round'] - 1] if frac else 0.0):.3g}% of S's box -> {output} (not certified: "
          "run pcbf-certify)", flush=True)
    return 0


def _cap(text: str) -> float | None:
    """A float >= 1, or None for 'none'."""
    if text.strip().lower() == "none":
        return None
    return _finite_float(text)


def _limit_torch_threads() -> None:
    """One intra-op thread unless PCBF_TORCH_THREADS says otherwise.

    The networks are small: on 2 cores a second thread buys little and, on a loaded
    machine, makes each small matmul many times slower.
    """
    import os

    try:
        threads = int(os.environ.get("PCBF_TORCH_THREADS", "1"))
    except ValueError:
        raise InputError("PCBF_TORCH_THREADS must be an integer") from None
    torch.set_num_threads(max(threads, 1))


def _config_from_args(args):
    try:
        return TrainConfig(
            method=args.method,
            sampling=args.sampling,
            volume_domain=args.volume_domain,
            iterations=args.iterations,
            init_iterations=min(args.init_iterations, args.iterations),
            final_iterations=min(args.final_iterations, args.iterations),
            samples=args.samples,
            hidden=args.hidden,
            activation=args.activation,
            output=args.output_layer,
            gamma=args.gamma,
            margin=args.margin,
            lr=args.lr,
            exit_weight=args.exit_weight,
            hard_exit_weight=args.hard_exit_weight,
            init_scale=args.init_scale,
            output_bias=args.output_bias,
            eps_cap=args.eps_cap,
            lambda_feas=args.lambda_feas,
            lambda_vol=args.lambda_vol,
            input_homotopy=args.input_homotopy,
            attack_points=args.attack_points,
            beta=args.beta,
            eps_lb=args.eps_lb,
            eps_ub=args.eps_ub,
            seed=args.seed,
        )
    except ValueError as exc:
        raise InputError(str(exc)) from None


def _check_network(system, config) -> None:
    """Refuse, before training, a network the model file cannot hold, or a safe set with no sample to train on."""
    in_features = feature_count(system.periodic)  # as NeuralBarrier: sin and cos of a periodic state
    sizes = [in_features, *config.hidden, 1]
    parameters = sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:]))
    if parameters > MAX_PARAMETERS:
        raise InputError(f"--hidden {','.join(map(str, config.hidden))} gives {parameters} parameters for "
                         f"'{system.name}'; a model file holds at most {MAX_PARAMETERS}")
    # Training samples S = {h >= 0} by rejection from its box and cannot start without a sample: the same draws
    # as the trainer's pool (learner.sampling.SafeSetPool refuses the same, but only once the trainer is built).
    if len(sample_safe_set(system, config.pool_size, np.random.default_rng(config.seed))) == 0:
        lo, hi = system.safe_set_bounds()
        raise InputError(f"system '{system.reference}': no sample of S = {{h >= 0}} found in the trainer's budget of "
                         f"uniform draws from the box {np.round(lo, 6).tolist()}..{np.round(hi, 6).tolist()}: "
                         "{h >= 0} is empty, or a tiny part of that box (give the system a safe_box around S)")


def run(argv=None) -> int:

    args = build_parser().parse_args(argv)
    config = None if args.method == "sos" else _config_from_args(args)
    names = [key for key, _ in args.param]
    twice = sorted({key for key in names if names.count(key) > 1})
    if twice:
        raise InputError(f"--param {twice[0]} is given more than once")
    if args.rounds == 0 and not args.resume and args.loop_seconds is not None:
        raise InputError("--loop-seconds is the learn-verify loop's budget: add --rounds N")
    if args.rounds == 0 and not args.resume and (args.proof_boxes is not None or args.proof_seconds is not None):
        raise InputError("--proof-boxes and --proof-seconds are the learn-verify loop's proof budget: add --rounds N")
    _limit_torch_threads()
    system = get_system(args.system, dict(args.param))
    output = Path(args.output)
    if output.exists() and output.is_dir():
        raise InputError(f"{output}: is a directory")
    check_output_file(output)  # a folder that cannot hold the model file fails now, not after the training
    if output.is_file() and output.stat().st_size > 0 and not args.resume and not zipfile.is_zipfile(output):
        # A model file is a torch zip archive: anything else there (a README typed after -o) is not overwritten.
        raise InputError(f"{output}: exists and is not a model file; choose another -o (it is not overwritten)")
    spec = cluster_spec(args)  # --workers 0, both flags or a malformed address: one line, before any training
    if args.method == "sos":
        if spec is not None:
            raise InputError("--workers and --scheduler apply to the neural learn-verify loop, not to --method sos "
                             "(its synthesis is one convex program)")
        if args.rounds == 0 and (args.kernel is not None or args.kernel_grid is not None or args.kernel_cache is not None):
            raise InputError("--kernel, --kernel-grid and --kernel-cache apply to the learn-verify loop: add --rounds N")
        return _run_sos(args, system, output)
    _check_network(system, config)
    if args.rounds > 0 or args.resume:

        loop = LoopConfig(rounds=max(args.rounds, 1), seconds=args.loop_seconds, **_proof_budget(args))
        kernel = kernel_from_args(args, system, "pcbf-train", quiet=args.quiet)
        with open_session(spec) as session:  # None without --workers/--scheduler: the checks run here
            checks = functools.partial(round_checks, kernel=kernel, run=cluster_checks(session))
            result = run_loop(system, config, loop, output, resume=args.resume, verbose=not args.quiet, kernel=kernel,
                              checks=checks)
        print(result.summary_line(), flush=True)
        return 0 if result.certified else 1
    if args.kernel is not None or args.kernel_grid is not None or args.kernel_cache is not None:
        raise InputError("--kernel, --kernel-grid and --kernel-cache apply to the learn-verify loop: add --rounds N")
    if spec is not None:
        raise InputError("--workers and --scheduler apply to the learn-verify loop's checks: add --rounds N "
                         "(training alone runs in this process)")
    start = time.perf_counter()
    trainer = Trainer(system, config)
    if args.quiet:
        trainer.say = None
    bar, callback = make_progress(config.iterations, not args.quiet, f"train {system.name}")
    try:
        trainer.run(callback)
    finally:
        bar.close()
    seconds = time.perf_counter() - start
    history = trainer.history.to_dict()
    training = {**config.to_dict(), "seconds": seconds, "system": system.reference, "adapted": trainer.adapted()}
    try:
        save_model(output, trainer.barrier, training, history, extra={"hard_set": trainer.hard_x})
    except OSError as exc:
        raise InputError(f"cannot write the model file {output}: {exc.strerror or exc}") from None
    frac = history["volume_fraction"][-1] if history["volume_fraction"] else float("nan")
    required = trainer.required_fraction()
    held = "" if required is None else f", {100 * required:.1f}% of the required states' samples inside C"
    print(
        f"pcbf-train: {system.name} {config.method}/{config.sampling} seed {config.seed}: "
        f"{config.iterations} iterations in {seconds:.1f} s, L_vol {history['loss_vol'][-1]:.4g}, "
        f"L_feas {history['loss_feas'][-1]:.4g}, C holds {100 * frac:.1f}% of S's samples{held} -> {output}",
        flush=True,
    )
    return 0


def main(argv=None) -> int:
    return run_guarded("pcbf-train", lambda: run(argv))
