"""The learn-verify loop: train, falsify fast, feed counterexamples back, prove.

This is the only module that uses both the learner and the certifier.  Each round:

1. fast falsification: a dense grid of the condition and a few IPOPT starts;
2. if nothing is found, the interval proof of the condition and of the edge rule;
3. counterexamples (and, after an inconclusive proof, the undecided boxes) join the
   learner's hard set with a small cloud of neighbours, and training continues with
   a feasibility-first fine-tune.

The best certified model is kept (largest certified area, then coverage); a worse
model never replaces it.  After every round the model file is rewritten (atomically)
with the loop state, so an interrupted run resumes from its last saved round.
"""

from __future__ import annotations

import copy
import functools
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from certify.required import prove_required
from certify.run import Checks
from learner.sampling import neighbourhood
from learner.train import TrainConfig, Trainer
from pcbf_verify.app.loop_events import loop_end_events
from pcbf_verify.app.progress import make_progress
from pcbf_verify.checkpoint import load_model, save_model
from pcbf_verify.errors import InputError
from pcbf_verify.systems.base import ControlAffineSystem


@dataclass
class LoopConfig:
    """Budgets of the loop; the defaults certify the 2-D catalog systems."""

    rounds: int = 6
    seconds: float | None = None  # wall-clock budget of the whole loop
    margin: float = 0.0  # the certified margin (training uses its own, larger one)
    fast_grid: int = 400
    starts: int = 20
    # The proof's budget is its boxes, so a round's verdict does not depend on the machine's load (a budget of
    # 40 s used to leave the double integrator's scale-0.995 try inconclusive at load 8 and decided it when idle);
    # the seconds are a backstop only.  100 000 boxes are 5-30x what the 2-D catalog's proofs take (3-20k).
    proof_max_seconds: float = 300.0
    proof_max_boxes: int = 100_000
    finetune_iterations: int = 300
    # A fine-tune that shrinks C stops once it has fixed this round's counterexamples (checked every this many steps,
    # from finetune_min_iterations on; 0: always finetune_iterations steps), see _fine_tune
    finetune_check_every: int = 25
    finetune_min_iterations: int = 50
    neighbours: int = 16
    neighbour_radius: float = 0.01  # as a fraction of the width of X per state
    # The training margin grows by margin_growth after each of the first slow_margin_rounds rounds that are not
    # certified, by late_margin_growth after later ones.  Measured (docs/training.md): 1.1 throughout certified the
    # double integrator at 97.2-97.4 % on five seeds (1.25 throughout: 96.7-97.0 %) but left pendulum_lqr's seed 3
    # uncertified in 10 rounds (1.25: certified in round 10); the switch after 6 slow rounds cost the double
    # integrator's seed 1 (7 rounds failed before its certificate) 0.8 points, hence 7.
    margin_growth: float = 1.1
    late_margin_growth: float = 1.25
    slow_margin_rounds: int = 7
    # After the first certificate, growth rounds: Pareto steps from each certified network (its volume band lowered by
    # expand_eps_factor) then the round's checks, a refuted one fine-tuned as before; the best certified network is kept,
    # so they never lose the certificate or shrink the certified set.  They stop after grow_rounds, or once
    # grow_patience rounds have passed since the best certified one, or they have taken grow_time_factor times as long
    # as the loop took to its first certificate (training included; at least grow_min_seconds).  Measured
    # (docs/training.md, eleventh session): pendulum_lqr seed 4 from 89.1 % of the kernel to 92.5 %.
    grow_rounds: int = 12
    grow_patience: int = 3
    grow_time_factor: float = 1.0
    grow_min_seconds: float = 60.0
    expand_iterations: int = 300  # Pareto steps of each expansion (0: no growth rounds)
    expand_eps_factor: float = 0.8  # Omega_beta's band is lowered by this factor before an expansion
    grow_scales: tuple = (0.98, 0.99, 0.995)  # after the certificate: output scales s < 1 tried, largest C first
    grow_passes: int = 3  # ... again on the scaled network while the smallest scale certifies, at most this often
    grow_proof_seconds: float = 300.0  # backstop of each scaled try's proof ...
    grow_proof_boxes: int = 30_000  # ... whose budget is its boxes (a scaled set needing 3x the boxes of C: refused)

    def __post_init__(self):
        if self.rounds < 1 or self.fast_grid < 2 or self.starts < 0 or self.finetune_iterations < 1:
            raise ValueError("rounds >= 1, fast_grid >= 2, starts >= 0 and finetune_iterations >= 1 are required")
        if not (self.margin_growth >= 1 and self.late_margin_growth >= 1):
            raise ValueError("margin_growth and late_margin_growth must be >= 1")
        for name in ("slow_margin_rounds", "finetune_check_every", "finetune_min_iterations", "grow_passes", "grow_rounds",
                     "grow_patience", "expand_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0")
        if not (self.grow_time_factor >= 0 and self.grow_min_seconds >= 0):
            raise ValueError("grow_time_factor and grow_min_seconds must be >= 0")
        self.grow_scales = tuple(float(v) for v in self.grow_scales)
        if not all(0 < v < 1 for v in self.grow_scales):
            raise ValueError("grow_scales must lie in (0, 1)")


@dataclass
class RoundRecord:
    round: int
    seconds: float
    area_C: float
    coverage: float | None
    leak: float | None
    min_margin: float | None
    counterexamples: int
    proof: str  # passed / failed / inconclusive / not run
    edge: str
    undecided_boxes: int
    certified: bool
    train_margin: float
    counterexample_points: list = field(default_factory=list)  # up to 50, for the report and the tests
    kind: str = "round"  # "round": the network as trained; "scale s": its output layer times s (see _grow_by_scaling)
    proof_seconds: float | None = None  # the proof's own time (None: it did not run)
    finetune_steps: int = 0  # the steps of the fine-tune after this round (0: none; fewer than configured: stopped early)
    expand_steps: int = 0  # the Pareto steps of the expansion after this certified round (0: none)
    required_in_C: float | None = None  # share of the training's samples of the required states inside C (None: none)


@dataclass
class LoopResult:
    system: ControlAffineSystem
    barrier: object  # the model written: the best certified one, else the last
    certified: bool
    rounds: list[RoundRecord] = field(default_factory=list)
    seconds: float = 0.0
    output: Path | None = None

    def summary_line(self) -> str:
        certified = [r for r in self.rounds if r.certified]
        best = max(certified, key=lambda r: r.area_C) if certified else (self.rounds[-1] if self.rounds else None)
        cov = f", coverage {100 * best.coverage:.1f}% of the kernel" if best is not None and best.coverage is not None else ""
        area = f", area of C {best.area_C:.3f}" if best is not None else ""
        state = "certified (sound)" if self.certified else "not certified"
        checks = sum(r.kind != "round" for r in self.rounds)
        rounds = len(self.rounds) - checks
        done = f"{rounds} round{'s' * (rounds != 1)}" + (f" and {checks} scale check{'s' * (checks != 1)}" if checks else "")
        return f"pcbf-train: {self.system.name}: {state} after {done} in {self.seconds:.1f} s{area}{cov} -> {self.output}"


def _box_centres(boxes: np.ndarray) -> np.ndarray:
    if boxes is None or len(boxes) == 0:
        return np.zeros((0, 0))
    boxes = np.asarray(boxes)
    return (boxes[:, 0] + boxes[:, 1]) / 2 if boxes.ndim == 3 else boxes


def round_checks(barrier, loop: LoopConfig, seed: int, kernel=None, run: Checks | None = None):
    """Grid and NLP; then, if they find nothing, the proof and the edge check.

    ``kernel`` (a pcbf_verify.groundtruth.KernelChoice, None: the system's closed form) gives coverage and leak;
    ``run`` the check functions (default the real ones; ``certify.distributed.cluster_checks`` for a Dask cluster).
    """
    run = run or Checks()
    grid = run.grid(barrier, margin=loop.margin, resolution=loop.fast_grid, seed=seed,
                    **(kernel.grid_arguments() if kernel is not None else {}))
    nlp = run.nlp(barrier, margin=loop.margin, starts=loop.starts, seed_points=grid.artifacts.get("seed_points"),
                  seed=seed)
    found = [*grid.counterexamples, *nlp.counterexamples]
    proof = edge = None
    if not found:
        proof = run.prove(barrier, margin=loop.margin, max_seconds=loop.proof_max_seconds, max_boxes=loop.proof_max_boxes)
        found = list(proof.counterexamples)
        if proof.status == "passed":  # the edge proof has the proof's budget, as in pcbf-certify
            edge = run.prove_edge(barrier, max_seconds=loop.proof_max_seconds, max_boxes=loop.proof_max_boxes)
            found += list(edge.counterexamples)
    return grid, nlp, proof, edge, found


@dataclass
class _LoopRun:
    """One run of the loop: what it was given and what it has found so far (the training margin is the trainer's)."""

    config: TrainConfig
    loop: LoopConfig
    output: Path
    trainer: Trainer
    checks: Callable
    verbose: bool
    start: float
    records: list = field(default_factory=list)
    best: dict | None = None
    checked: dict | None = None  # the weights the last round checked (what the model file holds when none certified)
    tight: list = field(default_factory=list)  # (round, undecided boxes) of each proof left with thin boxes only

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def out_of_time(self) -> bool:
        return self.loop.seconds is not None and self.elapsed() > self.loop.seconds


def _loop_state(run: _LoopRun) -> dict:
    trainer = run.trainer
    return {
        "config": asdict(run.loop),
        "rounds": [asdict(r) for r in run.records],
        "hard_set": trainer.hard_x.clone(),
        "train_margin": float(trainer.margin),
        "generator_state": trainer.generator.get_state(),
        "optimizer": _optimizer_state(trainer.optimizer),
        "best": run.best,
    }


def _optimizer_state(optimizer) -> dict:
    """The optimizer's state with list positions for its integer keys (the model file keeps str keys only)."""
    sd = optimizer.state_dict()
    order = sorted(sd["state"])
    return {"param_groups": sd["param_groups"], "state": [sd["state"][k] for k in order], "keys": order}


def _optimizer_state_back(saved: dict) -> dict:
    groups = [{**g, "betas": tuple(g["betas"])} if "betas" in g else g for g in saved["param_groups"]]
    return {"param_groups": groups, "state": {int(k): v for k, v in zip(saved["keys"], saved["state"])}}


def _save(run: _LoopRun, checked_state: dict) -> None:
    # The file holds the best certified network, else the network the last round checked (the one
    # its record describes), never an unchecked fine-tune; the loop state lets a resume continue.
    trainer = run.trainer
    barrier = copy.deepcopy(trainer.barrier)
    barrier.mlp.load_state_dict(run.best["state_dict"] if run.best is not None else checked_state)
    # As configured; what the loop and training adapted (margin growth, restarts' lr) beside it.
    training = {**run.config.to_dict(), "seconds": run.elapsed(), "system": trainer.system.reference,
                "adapted": trainer.adapted()}
    extra = {
        "hard_set": trainer.hard_x.clone(),
        "loop": _loop_state(run),
        "current_state_dict": {k: v.detach().clone() for k, v in trainer.barrier.mlp.state_dict().items()},
    }
    try:
        save_model(run.output, barrier, training, trainer.history.to_dict(), extra=extra)
    except OSError as exc:  # e.g. the disk filled up between rounds: one line, the last file written stays whole
        raise InputError(f"cannot write the model file {run.output}: {exc.strerror or exc}") from None


def _say(verbose: bool, text: str) -> None:
    # The loop's lines are its log: on stdout beside the summary line (``pcbf-train ... > train.log``),
    # flushed one by one, so a log written to a file shows each round as it ends, not at exit.
    if verbose:
        print(text, file=sys.stdout, flush=True)


def run_loop(
    system: ControlAffineSystem,
    config: TrainConfig,
    loop: LoopConfig,
    output: Path,
    resume: bool = False,
    verbose: bool = True,
    kernel=None,
    checks: Callable | None = None,
) -> LoopResult:
    """Run the learn-verify loop and write the model file after every round.

    ``kernel`` is the viability kernel the rounds' coverage is measured against: a
    pcbf_verify.groundtruth.KernelChoice (``pcbf-train --kernel``), or None for the system's closed form.
    ``checks(barrier, loop, seed)`` runs one round's checks (default: ``round_checks`` with that kernel).
    (Eight parameters: the system, the two frozen configurations and the file are the run; resume, verbose,
    kernel and checks say how to run it. Budgets belong in LoopConfig, not here.)
    """
    checks = checks or functools.partial(round_checks, kernel=kernel)
    start = time.perf_counter()
    output = Path(output)
    records: list[RoundRecord] = []
    best: dict | None = None
    if resume:
        trainer, records, best, elapsed = _resume(output, system, config)
        trainer.say = trainer.say if verbose else None
        start -= elapsed
    else:
        trainer = Trainer(system, config)
        if not verbose:
            trainer.say = None  # --quiet: collapse events stay in the history and the model file
        bar, callback = make_progress(config.iterations, verbose, f"train {system.name}")
        try:
            trainer.run(callback)
        finally:
            bar.close()
    run = _LoopRun(config, loop, output, trainer, checks, verbose, start, records, best)
    first_round = len(records)
    for index in range(first_round, first_round + loop.rounds):
        if run.out_of_time():
            _say(verbose, f"  loop budget of {loop.seconds:g} s spent")
            break
        if _round(run, index):
            break
    if run.best is not None and not run.out_of_time():
        _grow(run)
    if run.best is None and run.records:
        events = loop_end_events(run.records, run.tight, run.config.shrink_factor, first_round)
        history = trainer.history
        for kind, remedy, message in events:
            trainer.record_event(trainer.step_count, kind, history.volume_fraction[-1] if history.volume_fraction
                                 else 0.0, remedy, message)
        if events and run.checked is not None:
            _save(run, run.checked)  # the model file records the events beside the network the last round checked
    result_barrier = trainer.barrier
    if run.best is not None or run.records:
        result_barrier = load_model(output, system=system).barrier if output.exists() else trainer.barrier
    return LoopResult(system, result_barrier, run.best is not None, run.records, run.elapsed(), output)


def _round(run: _LoopRun, index: int) -> bool:
    """One round: check the trainer's network and, if refuted, fine-tune on what was found; True: certified."""
    trainer, loop, system = run.trainer, run.loop, run.trainer.system
    t0 = time.perf_counter()
    barrier = trainer.barrier
    record, certified, found, proof = _checked_round(run, barrier, loop, run.config.seed + index, index)
    checked_state = {k: v.detach().clone() for k, v in barrier.mlp.state_dict().items()}
    run.checked = checked_state
    run.best = _kept_best(run.best, record, checked_state)
    if proof is not None and proof.status == "inconclusive" and proof.figures.get("stopped_by") == "done":
        run.tight.append((index, int(proof.figures.get("undecided_boxes", 0))))
    if not certified:
        hard = [np.array([c.x for c in found])] if found else []
        if proof is not None and proof.status == "inconclusive":
            hard.append(_box_centres(proof.artifacts.get("undecided")))
        # Counterexamples (or undecided boxes) show c dipping below the certified margin where
        # the sampled training saw no violation: a larger training margin lifts c everywhere, not
        # only at the points found (measured on the double integrator: with the margin fixed,
        # new counterexamples kept appearing beside the fixed ones for 6 rounds). Slowly at first (a margin
        # larger than needed costs C), faster once the slow rounds are spent (a system whose c varies
        # more between samples needs a larger margin; see LoopConfig).
        failed = sum(r.kind == "round" and not r.certified for r in run.records)  # before this round's record
        trainer.margin *= loop.margin_growth if failed < loop.slow_margin_rounds else loop.late_margin_growth
        points = np.concatenate([h for h in hard if h.size]) if any(h.size for h in hard) else np.zeros((0, system.n))
        rng = np.random.default_rng([run.config.seed, index])  # per round, so a resumed run draws the same clouds
        cloud = neighbourhood(points[:400], system, loop.neighbours, loop.neighbour_radius, rng)
        trainer.add_hard_points(cloud)
        record.finetune_steps = _fine_tune(trainer, loop, len(cloud), run.verbose, f"round {index} fine-tune")
    record.seconds = time.perf_counter() - t0
    run.records.append(record)
    _say_round(run.verbose, record)
    _save(run, checked_state)
    return certified


def _grow(run: _LoopRun) -> None:
    """After the first certificate: the growth rounds (``LoopConfig.grow_rounds``), then output scaling of the best.

    Each growth round starts from an expansion of the last certified network, or from the fine-tune of a refuted
    expansion; the best certified network (largest area of C) is what the file holds throughout, so growing
    never loses the certificate.  The scaling then starts from that best network.
    """
    loop, trainer = run.loop, run.trainer
    if loop.grow_rounds > 0 and loop.expand_iterations > 0:
        first, searched = run.records[-1].round + 1, run.elapsed()
        budget = max(loop.grow_time_factor * searched, loop.grow_min_seconds)
        for index in range(first, first + loop.grow_rounds):
            last = run.records[-1]
            if (run.out_of_time() or last.round - run.best["round"] >= loop.grow_patience
                    or run.elapsed() - searched > budget):
                break
            if last.certified:  # (a refuted round has been fine-tuned already)
                last.expand_steps = _expand(trainer, loop, run.verbose, last.round)
            _round(run, index)
        trainer.barrier.mlp.load_state_dict(run.best["state_dict"])
    if not run.out_of_time():
        _grow_by_scaling(run)


def _kept_best(best: dict | None, record: RoundRecord, state: dict) -> dict | None:
    """Return the best certified network after ``record``: its own entry if it certified a larger set, else ``best``."""
    if record.certified and (best is None or record.area_C > best["area_C"]):
        return {"state_dict": state, "area_C": record.area_C, "coverage": record.coverage, "round": record.round}
    return best


def _checked_round(run: _LoopRun, barrier, loop: LoopConfig, seed: int, index: int, kind: str = "round"):
    """Run one round's checks on ``barrier`` with ``loop``'s budgets; return (record, certified, counterexamples, proof)."""
    grid, nlp, proof, edge, found = run.checks(barrier, loop, seed)
    proved = proof is not None and proof.status == "passed" and edge is not None and edge.status == "passed"
    # A proof over an empty C is vacuous: the loop does not count it as a certified barrier.
    certified = proved and grid.figures.get("points_in_C", 0) > 0
    if certified and barrier.system.required:
        # pcbf-certify would call a C that is not shown to hold the required states vacuous (certify.required).
        certified = prove_required(barrier).status == "passed"
    record = RoundRecord(
        round=index,
        seconds=0.0,
        area_C=float(grid.figures.get("area_C", 0.0)),
        coverage=grid.figures.get("coverage"),
        leak=grid.figures.get("leak"),
        min_margin=grid.figures.get("min_margin"),
        counterexamples=len(found),
        proof=proof.status if proof is not None else "not run",
        edge=edge.status if edge is not None else "not run",
        undecided_boxes=int(proof.figures.get("undecided_boxes", 0)) if proof is not None else 0,
        certified=certified,
        train_margin=run.trainer.margin,
        required_in_C=run.trainer.required_fraction(barrier),
        counterexample_points=[list(map(float, c.x)) for c in found[:50]],
        kind=kind,
        proof_seconds=float(proof.seconds) if proof is not None else None,
    )
    return record, certified, found, proof


def _say_round(verbose: bool, record: RoundRecord) -> None:
    cov = f" coverage {100 * record.coverage:.1f}%" if record.coverage is not None else ""
    mm = f"{record.min_margin:.4f}" if record.min_margin is not None else "n/a"
    what = "" if record.kind == "round" else f" ({record.kind})"
    tuned = f", fine-tune {record.finetune_steps} steps" if record.finetune_steps else ""
    held = f", required states {100 * record.required_in_C:.1f}% in C" if record.required_in_C is not None else ""
    _say(
        verbose,
        f"  round {record.round}{what}: area {record.area_C:.3f}{cov}, min c {mm}, counterexamples {record.counterexamples}, "
        f"proof {record.proof}, edge {record.edge}{held}{tuned} ({record.seconds:.1f} s)",
    )


def _grow_by_scaling(run: _LoopRun) -> None:
    """After a certificate, check the certified network with its output scaled by each of ``loop.grow_scales``.

    The scaled sets are nested and all contain C, so the smallest scale that certifies gives
    the largest certified set: scales are tried from the smallest up and the first that
    certifies is kept (a failed try costs one grid and a few NLP starts).  The fine-tune
    leaves slack in c on C's boundary (its training margin is above the certified margin);
    this spends part of it on a larger set (measured on the double integrator: scale 0.995
    adds 0.1 point of the kernel, 0.98 would add 0.35 but is refuted).

    When the smallest scale certifies at once, there may be slack left: the scales are tried again
    on the network just certified, at most ``loop.grow_passes`` passes in all (measured on the
    inverted pendulum, seed 4: 0.98 certified first, then 0.98 x 0.99 from 96.96 % to 97.09 %).
    Each try is labelled with its scale of the network as trained.
    """
    loop, trainer = run.loop, run.trainer
    budget = replace(loop, proof_max_seconds=min(loop.proof_max_seconds, loop.grow_proof_seconds),
                     proof_max_boxes=min(loop.proof_max_boxes, loop.grow_proof_boxes))
    base, total = trainer.barrier, 1.0
    for _ in range(loop.grow_passes):
        first_certified = None
        for position, scale in enumerate(sorted(loop.grow_scales)):
            if run.out_of_time():
                return
            t0 = time.perf_counter()
            index = len(run.records)
            candidate = base.scaled_copy(scale)
            record, certified, _, _ = _checked_round(run, candidate, budget, run.config.seed + index, index,
                                                     f"scale {total * scale:.6g}")
            record.seconds = time.perf_counter() - t0
            run.records.append(record)
            _say_round(run.verbose, record)
            state = {k: v.detach().clone() for k, v in candidate.mlp.state_dict().items()}
            kept = _kept_best(run.best, record, state)
            if kept is not run.best:
                run.best = kept
                trainer.barrier.mlp.load_state_dict(state)
            _save(run, state)
            if certified:
                first_certified = position == 0
                base, total = candidate, total * scale
                break
        if not first_certified:
            return


def _expand(trainer: Trainer, loop: LoopConfig, verbose: bool, index: int) -> int:
    """Try to grow a certified set: lower the volume band and take Pareto steps (the next round checks); return the steps."""
    if trainer.eps_ub is not None:
        trainer.eps_ub *= loop.expand_eps_factor
        trainer.eps_lb *= loop.expand_eps_factor
    return _train_steps(trainer, "pareto", loop.expand_iterations, verbose, f"round {index} expand")


def _resume(output: Path, system: ControlAffineSystem, config: TrainConfig):
    """Rebuild the trainer from a saved round: network, hard set, optimizer and sampling state."""
    model = load_model(output, system=system)
    state = model.payload.get("loop")
    if not isinstance(state, dict) or "rounds" not in state:
        raise InputError(f"{output}: holds no loop state to resume from")
    try:
        return _restore(model, state, system, config)
    except (KeyError, ValueError, RuntimeError, TypeError, AttributeError, IndexError) as exc:
        # The loader checked the file's types; what the loop state says must also fit this network.
        raise InputError(f"{output}: loop state is damaged ({type(exc).__name__}: {' '.join(str(exc).split())[:200]})") \
            from None


def _restore(model, state: dict, system: ControlAffineSystem, config: TrainConfig):
    saved = model.training
    # The network's shape comes from the file: a resumed run keeps the architecture it was trained with.
    config = replace(config, **{k: (tuple(saved[k]) if k == "hidden" else saved[k])
                                for k in ("hidden", "activation", "gamma") if k in saved},
                     output=model.barrier.output)
    trainer = Trainer(system, config, barrier=model.barrier)
    adapted = saved.get("adapted") if isinstance(saved.get("adapted"), dict) else {}
    for key in ("lr", "lambda_feas", "final_volume_weight"):  # what training had adapted when the file was written
        if isinstance(adapted.get(key), float) and adapted[key] > 0:
            setattr(trainer, key, adapted[key])
    # The step counter and the homotopy factor together say where the input homotopy stands (Trainer.input_scale):
    # a resumed run's fine-tunes see U itself, as the uninterrupted run's do, and its history's steps go on.
    if isinstance(adapted.get("input_homotopy"), float) and adapted["input_homotopy"] >= 1:
        trainer.homotopy = adapted["input_homotopy"]
    if isinstance(adapted.get("steps"), int) and not isinstance(adapted["steps"], bool) and adapted["steps"] >= 0:
        trainer.step_count = adapted["steps"]
    current = model.payload.get("current_state_dict")
    if isinstance(current, dict):
        trainer.barrier.mlp.load_state_dict(current)
    trainer.barrier.train()
    hard = state.get("hard_set")
    if isinstance(hard, torch.Tensor) and len(hard):
        trainer.add_hard_points(hard.numpy())
    trainer.optimizer.load_state_dict(_optimizer_state_back(state["optimizer"]))
    trainer.generator.set_state(state["generator_state"])
    trainer.history.__dict__.update({k: list(v) for k, v in model.history.items() if k in trainer.history.__dict__})
    records = [RoundRecord(**r) for r in state["rounds"]]
    best = state.get("best")
    if best is not None:  # the held certificate: it must fit this network, or the next save would fail
        if not (isinstance(best, dict) and isinstance(best.get("area_C"), (int, float))):
            raise ValueError("best is not a record of a certified round")
        copy.deepcopy(trainer.barrier.mlp).load_state_dict(best["state_dict"])
    trainer.margin = float(state.get("train_margin", config.margin))
    return trainer, records, best, float(saved.get("seconds", 0.0))


def _fine_tune(trainer: Trainer, loop: LoopConfig, cloud: int, verbose: bool, desc: str) -> int:
    """The feasibility-first fine-tune after a refuted round; return the steps it took.

    ``cloud`` is how many points this round added to the end of the hard set (its counterexamples and their clouds).
    Every ``loop.finetune_check_every`` steps (after ``finetune_min_iterations``) it stops early when it has done
    its work and goes on only at a cost: those points satisfy the training margin (or have left C), no sample of
    the last ``finetune_check_every`` steps violated it, and C holds less of S than before the fine-tune (on the
    pool's fixed samples, ``Trainer.quality``).  A fine-tune that grows C runs its ``finetune_iterations`` steps.
    Measured (docs/training.md): pendulum_lqr's fine-tunes each gave back 0.5-1.5 points of the kernel after the
    counterexamples were fixed, and the double integrator's grow C.
    """
    every, total = loop.finetune_check_every, loop.finetune_iterations
    if every <= 0 or cloud == 0:
        return _train_steps(trainer, "feasibility", total, verbose, desc)
    points = trainer.hard_x[-cloud:]
    values = {k: v[-cloud:] for k, v in trainer.hard_values.items()}
    before = trainer.quality()[0]
    clean = 0  # steps running whose samples showed no violation

    def done(step: int, info: dict) -> bool:
        nonlocal clean
        clean = clean + 1 if info["violation_fraction"] == 0 else 0
        if step < loop.finetune_min_iterations or step % every or clean < every:
            return False
        c, h_theta = (t.detach() for t in trainer.barrier.condition_torch(points, values))
        return bool(torch.all((c >= trainer.margin) | (h_theta < 0))) and trainer.quality()[0] < before

    return _train_steps(trainer, "feasibility", total, verbose, desc, done)


def _train_steps(trainer: Trainer, phase: str, count: int, verbose: bool, desc: str,
                 done: Callable[[int, dict], bool] | None = None) -> int:
    """Up to ``count`` training steps of one phase with a progress bar (fine-tune and expansion rounds).

    ``done(step, info)`` after each step ends them early; return the steps taken.
    """
    bar, callback = make_progress(count, verbose, desc)
    try:
        for i in range(count):
            info = trainer.step(phase)
            callback(i + 1, count, {"phase": phase, **info})
            if done is not None and done(i + 1, info):
                return i + 1
    finally:
        bar.close()
    return count
