"""The training loop: linear-combination initialization, the Pareto phase, a feasibility-first finish.

Deterministic for a seed: numpy and torch generators are seeded from it, torch
runs single precision-free (float64) on the CPU.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from typing import Callable

import numpy as np
import torch

from learner.attack import ViolationSearch
from learner.config import FEASIBILITY_PER, METHODS, SAMPLINGS, VOLUME_DOMAINS, VOLUME_UNITS, History, TrainConfig
from learner.losses import feasibility_terms, required_loss, volume_loss
from learner.pareto import REGION_CODES, pareto_direction
from learner.rate import default_gamma
from learner.sampling import SafeSetPool, boundary_points
from pcbf_verify.barrier import Alpha, NeuralBarrier
from pcbf_verify.errors import InputError
from pcbf_verify.ops.network import feature_columns
from pcbf_verify.systems.base import ControlAffineSystem

# The configuration and the history live in learner.config; they are offered here too, where callers look for them.
__all__ = ["FEASIBILITY_PER", "METHODS", "SAMPLINGS", "VOLUME_DOMAINS", "VOLUME_UNITS", "History", "TrainConfig", "Trainer",
           "make_barrier", "seed_everything", "train"]


def _flat_grad(loss: torch.Tensor, params: list, retain: bool) -> torch.Tensor:
    grads = torch.autograd.grad(loss, params, retain_graph=retain, allow_unused=True)
    return torch.cat([(g if g is not None else torch.zeros_like(p)).reshape(-1) for g, p in zip(grads, params)])


def _set_grad(params: list, flat: torch.Tensor) -> None:
    offset = 0
    for p in params:
        n = p.numel()
        p.grad = flat[offset : offset + n].view_as(p).clone()
        offset += n


def _say_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def seed_everything(seed: int) -> tuple[np.random.Generator, torch.Generator]:
    torch.manual_seed(seed)
    return np.random.default_rng(seed), torch.Generator().manual_seed(seed)


def make_barrier(system: ControlAffineSystem, config: TrainConfig) -> NeuralBarrier:
    """A fresh network whose output starts near zero, so C starts near S.

    The first layer starts ``init_scale`` times steeper than torch's default: C's edge
    must follow the kernel's boundary within a few hundredths of the state range, and
    Adam (steps of about lr per weight) takes most of the run to grow weights that far
    from the default scale (measured: 3x gives 92% instead of 89% of the double
    integrator's kernel at equal iterations, see docs/training.md).  Its weights on states that can never affect h
    (outside ``system.relevant_states``) start at zero (``config.zero_unreached``): the ring road's position along
    the road, whose random start collapsed training (docs/training.md, "A smooth barrier can cut C").
    """
    gamma = default_gamma(system) if config.gamma == "rate" else config.gamma
    barrier = NeuralBarrier(system, hidden=config.hidden, activation=config.activation, alpha=Alpha(gamma),
                            output=config.output)
    with torch.no_grad():
        barrier.mlp.layers[0].weight.mul_(config.init_scale)
        if config.zero_unreached:
            relevant = set(system.relevant_states)
            for i, columns in enumerate(feature_columns(barrier.periodic)):
                if i not in relevant:
                    barrier.mlp.layers[0].weight[:, columns] = 0.0
        barrier.mlp.layers[-1].weight.mul_(0.1)
        if config.output == "softplus":  # softplus(b) = output_start: MLP starts small and positive everywhere
            barrier.mlp.layers[-1].bias.fill_(math.log(math.expm1(config.output_start)))
        else:
            barrier.mlp.layers[-1].bias.fill_(config.output_bias)
    return barrier


class Trainer:
    """Holds the pool, the hard set and the optimizer; ``run`` trains for a number of steps."""

    def __init__(
        self,
        system: ControlAffineSystem,
        config: TrainConfig,
        barrier: NeuralBarrier | None = None,
        hard_set: np.ndarray | None = None,
    ):
        self.system = system
        self.config = config
        # What training adapts, beside the frozen configuration: the learning rate after collapse
        # restarts, and the training margin the learn-verify loop grows (both recorded in the model file).
        self.lr = float(config.lr)
        self.margin = float(config.margin)
        self.lambda_feas = float(config.lambda_feas)  # lowered by a collapse restart
        self.homotopy = float(config.input_homotopy)  # raised for a dip's second candidate
        self.final_volume_weight = float(config.final_volume_weight)  # raised when fine-tunes keep shrinking C
        self.say: Callable[[str], None] | None = _say_stderr  # collapse messages (None: silent; the history has them)
        self._block: list[float] | None = None  # C's fraction of S over the current fine-tune (see add_hard_points)
        self._block_start: float | None = None
        self._boosts = 0
        self.rng, self.generator = seed_everything(config.seed)
        self.barrier = barrier if barrier is not None else make_barrier(system, config)
        self.pool = SafeSetPool(system, config.pool_size, self.rng)
        self.required_x, self.required_h = self._required_samples()
        self._start_network(self.barrier)
        self.attack = self._new_attack(0)
        self.history = History()
        self.hard_x = torch.zeros((0, system.n), dtype=torch.float64)
        self.hard_values: dict = {}
        if hard_set is not None and len(hard_set):
            self.add_hard_points(hard_set)
            self._block = None  # training's own steps are not a fine-tune
        self.start = time.perf_counter()

    def _required_samples(self) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Samples of the system's required states and h there (None without any), drawn from their own generator.

        Their own generator (seeded from the seed), so that a system without required states trains step for
        step as before.  A required state outside the open safe set cannot lie in C: InputError.
        """
        if not self.system.required:
            return None, None
        points = self.system.sample_required(np.random.default_rng([self.config.seed, 17]), self.config.required_samples)
        h = self.system.h_values(points)
        if not np.all(h > 0):
            worst = points[int(np.argmin(h))]
            raise InputError(f"{self.system.name}: a required state lies outside the safe set (h = {float(np.min(h)):.3g} "
                             f"at {np.round(worst, 4).tolist()}), so no C inside S can contain it")
        return torch.as_tensor(points), torch.as_tensor(h)

    def _new_attack(self, restarts: int) -> ViolationSearch | None:
        """The violation search (learner.attack), from its own generator (per restart); None when attack_points is 0."""
        cfg = self.config
        if cfg.attack_points == 0:
            return None
        return ViolationSearch(self.system, cfg.attack_points, cfg.attack_trials, cfg.attack_scale, cfg.attack_refresh,
                               np.random.default_rng([cfg.seed, 23, restarts]))

    def attack_active(self) -> bool:
        """Whether the violation search joins this step's loss (from ``attack_start`` of the iterations on)."""
        return self.attack is not None and self.step_count >= self.config.attack_start * self.config.iterations

    def required_term(self) -> torch.Tensor | None:
        """required_weight x the required states' hinge (learner.losses.required_loss), or None without any."""
        if self.required_x is None or self.config.required_weight == 0:
            return None
        return self.config.required_weight * required_loss(self.barrier, self.required_x, self.required_h,
                                                            self.config.required_share)

    def required_fraction(self, barrier: NeuralBarrier | None = None) -> float | None:
        """The share of the required samples inside C of ``barrier`` (default: the trainer's); None without any."""
        if self.required_x is None:
            return None
        barrier = self.barrier if barrier is None else barrier
        with torch.no_grad():
            return float((self.required_h - barrier.delta(self.required_x) >= 0).double().mean())

    def _start_network(self, barrier: NeuralBarrier) -> None:
        """Train ``barrier`` from step 0: its optimizer, Omega_beta's band and the step counter start afresh."""
        cfg = self.config
        self.barrier = barrier
        self.params = [p for p in barrier.mlp.parameters()]
        self.optimizer = torch.optim.Adam(self.params, lr=self.lr)
        self.eps_ub = self.eps_first = cfg.eps_ub
        self.eps_lb = cfg.eps_lb
        self._violations: list[float] = []
        self.step_count = 0

    def adapted(self) -> dict:
        """What training changed from the configuration, for the model file beside ``config.to_dict()``."""
        return {"lr": self.lr, "margin": self.margin, "lambda_feas": self.lambda_feas,
                "final_volume_weight": self.final_volume_weight, "gamma": float(self.barrier.alpha.gamma),
                "input_homotopy": self.homotopy, "steps": int(self.step_count)}

    def add_hard_points(self, points: np.ndarray) -> None:
        """Counterexamples (and their neighbourhoods) that the feasibility loss always sees."""
        self._end_block()
        self._block = []  # the learn-verify loop fine-tunes after adding its counterexamples: watch C over it
        points = np.asarray(points, dtype=float).reshape(-1, self.system.n)
        points = np.clip(points, self.system.lo, self.system.hi)
        new = torch.as_tensor(points)
        self.hard_x = torch.cat([self.hard_x, new])
        self.hard_values = {k: torch.as_tensor(v) for k, v in self.system.evaluate(self.hard_x.numpy()).items()}

    def _feasibility_batches(self, x_s, v_s) -> list[tuple[torch.Tensor, dict, float]]:
        """(points, system values, exit weight) for the feasibility loss: samples, then the hard set.

        Boundary samples lie on {h_theta = 0}, where pushing them out of C only shrinks C,
        so the boundary baseline trains them with the hinge alone, as Liu et al. do.

        The hard set (counterexamples and a cloud around each) gets a weaker exit term: at full
        weight it dents C around every counterexample at once, and the fine-tune gave back
        0.7 points of the double integrator's kernel; at 0.2 the counterexamples are fixed
        mostly by raising c (measured over seeds 0-2: certified coverage 96.8 % on average
        instead of 96.2 %, see docs/training.md).
        """
        cfg = self.config
        if cfg.sampling == "boundary":
            x, v = boundary_points(self.barrier, self.pool, cfg.boundary_samples, self.generator)
            batches = [(x, v, 0.0)]
        else:
            batches = [(x_s, v_s, cfg.exit_weight)]
        if len(self.hard_x):
            batches.append((self.hard_x, self.hard_values, cfg.hard_exit_weight))
        return batches

    def losses(self, phase: str = "pareto"):
        """(L_vol, L_feas, stats) on a fresh subset of the pool and the hard set, for a step of ``phase``."""
        cfg = self.config
        x_s, v_s = self.pool.subset(cfg.samples, self.generator)
        with torch.no_grad():
            h_theta_s = v_s["h"] - self.barrier.delta(x_s)
        inside = h_theta_s >= 0
        if cfg.volume_domain == "C" and inside.any():
            loss_vol = volume_loss(self.barrier, x_s[inside], units=cfg.volume_units)
        else:
            loss_vol = volume_loss(self.barrier, x_s, v_s["h"], cfg.volume_clamp, cfg.volume_leak, cfg.volume_units)
        vertices = self.training_vertices()
        parts = [feasibility_terms(self.barrier, x, v, self.margin, cfg.band, w, vertices)
                 for x, v, w in self._feasibility_batches(x_s, v_s)]
        hinge, counted, c = (torch.cat([p[i] for p in parts]) for i in range(3))
        if cfg.feasibility_per == "S" and phase != "feasibility":
            # Per sample of S (an option, not the default) where the two losses are traded: L_feas is an
            # integral over C, as L_vol is one over S, so shrinking C lowers it. Per sample of C the violators
            # that remain as C shrinks keep their weight, a feedback that emptied the Dubins car's C (seed 0:
            # 33.4 % of the kernel after a restart; per sample of S: 53.8 %, no restart). But the loop certified
            # less with it (double integrator seed 0: not certified in 6 rounds, seed 1: 96.84 %; the Dubins
            # car's loop shrank C to 28.9 %), so the default stays per sample of C; see docs/training.md.
            # The feasibility-first steps are per sample of C either way (per S there too: 96.45 % on seed 0).
            denominator = len(x_s) + int(counted[len(x_s):].sum()) if cfg.sampling == "inside" else int(counted.sum())
        else:
            denominator = int(counted.sum())
        loss_feas = hinge.sum() / max(denominator, 1)
        if self.attack_active():
            # Its own term, a mean over the search's points in C: they are where c is low by construction, so
            # they neither dilute the samples' term nor enter the violating share that moves Omega_beta.
            x_a, v_a = self.attack.step(self.barrier, self.pool.x)
            hinge_a, counted_a, _ = feasibility_terms(self.barrier, x_a, v_a, self.margin, cfg.band,
                                                      cfg.attack_exit_weight, vertices)
            loss_feas = loss_feas + cfg.attack_weight * hinge_a.sum() / max(int(counted_a.sum()), 1)
        stats = {
            "volume_fraction": float(inside.double().mean()),
            "violation_fraction": float(((c.detach() < self.margin) & counted).sum() / max(int(counted.sum()), 1)),
        }
        return loss_vol, loss_feas, stats

    def input_scale(self) -> float:
        """The homotopy's scale of U at the current step: ``homotopy`` at step 0, geometrically down to 1."""
        span = self.config.homotopy_fraction * self.config.iterations
        if self.homotopy <= 1 or self.step_count >= span:
            return 1.0
        return float(self.homotopy ** (1.0 - self.step_count / span))

    def training_vertices(self) -> torch.Tensor | None:
        """U's vertices scaled about their centre by ``input_scale()`` for the feasibility loss (None: U itself)."""
        scale = self.input_scale()
        if scale == 1.0:
            return None
        V = self.barrier.vertices
        centre = V.mean(dim=0)
        return centre + scale * (V - centre)

    def step(self, phase: str) -> dict:
        cfg = self.config
        loss_vol, loss_feas, stats = self.losses(phase)
        required = self.required_term()
        if required is not None:
            # A constraint, as the condition is: the required states join the feasibility side of every phase.
            loss_feas = loss_feas + required
        self.optimizer.zero_grad()
        lam = float("nan")
        if phase == "linear":
            (self.lambda_feas * loss_feas + cfg.lambda_vol * loss_vol).backward()
            region = 2
        elif phase == "feasibility":
            (self.lambda_feas * loss_feas + self.final_volume_weight * loss_vol).backward()
            region = 3
        else:
            if self.eps_ub is None:
                self.eps_ub = self.eps_first = float(loss_vol.detach())
                self.eps_lb = (1 - cfg.eps_width) * self.eps_ub if cfg.eps_adapt > 0 else cfg.eps_lb
            g_v = _flat_grad(loss_vol, self.params, retain=True)
            g_f = _flat_grad(loss_feas, self.params, retain=False)
            if cfg.normalize_gradients:
                g_v = g_v / g_v.norm().clamp_min(1e-30)
                g_f = g_f / g_f.norm().clamp_min(1e-30)
            d, lam, name = pareto_direction(
                g_v, g_f, float(loss_vol.detach()), float(loss_feas.detach()), cfg.beta, self.eps_lb, max(self.eps_ub, self.eps_lb)
            )
            self._adapt_eps(stats["violation_fraction"])
            if not torch.any(g_f != 0):
                # Every sample satisfies the condition: feasibility is an inactive constraint and
                # the min-norm step would be d = 0 (a stall).  Descend the volume loss alone.
                d = -g_v
            _set_grad(self.params, -d)
            region = REGION_CODES[name]
        self.optimizer.step()
        self.step_count += 1
        if self._block is not None:
            self._block.append(stats["volume_fraction"])
        info = {"loss_vol": float(loss_vol.detach()), "loss_feas": float(loss_feas.detach()), "region": region, "lam": lam, **stats}
        if self.step_count % cfg.log_every == 0 or self.step_count == 1:
            h = self.history
            h.iteration.append(self.step_count)
            h.loss_vol.append(info["loss_vol"])
            h.loss_feas.append(info["loss_feas"])
            h.region.append(region)
            h.lam.append(lam if np.isfinite(lam) else -1.0)
            h.volume_fraction.append(stats["volume_fraction"])
            h.violation_fraction.append(stats["violation_fraction"])
            h.seconds.append(time.perf_counter() - self.start)
        return info

    def _adapt_eps(self, violation_fraction: float) -> None:
        """Move Omega_beta: more volume loss allowed while samples violate, less once they do not.

        This is the dual of "L_feas = 0 subject to the largest C": the band settles where
        the sampled violations just vanish, so the Pareto phase ends on the feasible side.
        """
        cfg = self.config
        if cfg.eps_adapt <= 0:
            return
        self._violations.append(violation_fraction)
        if len(self._violations) < cfg.log_every:
            return
        mean = float(np.mean(self._violations))
        self._violations.clear()
        factor = 1 + cfg.eps_adapt if mean > cfg.violation_tolerance else 1 - cfg.eps_adapt
        self.eps_ub *= factor
        if cfg.eps_cap is not None and self.eps_first is not None:
            # Violations that shrinking C does not remove (noise, or points the network cannot
            # reach yet) would otherwise raise eps without end and collapse C; the hard set, the
            # exit term and the feasibility-first finish deal with them instead.
            self.eps_ub = min(self.eps_ub, cfg.eps_cap * self.eps_first)
        self.eps_lb = (1 - cfg.eps_width) * self.eps_ub

    def phases(self) -> list[tuple[str, int]]:
        cfg = self.config
        main = max(cfg.iterations - cfg.init_iterations - cfg.final_iterations, 0)
        if cfg.method == "linear":
            return [("linear", cfg.init_iterations + main), ("feasibility", cfg.final_iterations)]
        return [("linear", cfg.init_iterations), ("pareto", main), ("feasibility", cfg.final_iterations)]

    def set_lr(self, fraction: float) -> None:
        """Linear decay from lr to lr * lr_final_factor as ``fraction`` goes from 0 to 1."""
        scale = 1.0 - (1.0 - self.config.lr_final_factor) * min(max(fraction, 0.0), 1.0)
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr * scale

    def run(self, progress: Callable[[int, int, dict], None] | None = None) -> NeuralBarrier:
        """Train through the phases; after a collapse of C, restart from a fresh network at a lower learning rate.

        A collapse (C holding at most ``collapse_fraction`` of S's samples for ``collapse_steps`` steps) does not
        heal: the feasibility loss is zero on an empty C and the volume loss's gradient there is only its small
        leak.  Measured on pendulum_lqr (whose S is mostly outside the kernel): at lr = 1e-2 the linear-combination
        start emptied C within 200 steps; at 3e-3 it trains.

        A dip (C at most ``dip_fraction`` of S's samples that long, without collapsing) may heal, but slowly: the
        part of the kernel C lost early regrows through the volume loss's leak alone (pendulum_lqr seed 2 ended at
        61 % of its kernel).  Training then runs to its end, trains a second candidate as a restart would (and with
        the input homotopy of ``dip_homotopy``: a nearly valid start), and keeps the candidate with the larger C
        (unless it violates more), so a small kernel costs time, never the result.
        """
        cfg = self.config
        while True:
            fraction = self._run_phases(progress)
            if fraction is None:
                break
            self._restart("collapse", fraction,
                          f"C held {100 * fraction:.1f} % of S's samples for {cfg.collapse_steps} steps "
                          f"(below {100 * cfg.collapse_fraction:g} %)")
        if self._dip is not None and self._restart_left():
            first, first_quality = self._snapshot(), self.quality()
            self._restart("dip", self._dip, f"C held at most {100 * cfg.dip_fraction:g} % of S's samples for "
                          f"{cfg.collapse_steps} steps (mean {100 * self._dip:.1f} %) and may not have regrown",
                          keep="; the candidate with the larger C is kept")
            collapsed = self._run_phases(progress) is not None
            second_quality = None if collapsed else self.quality()
            better = second_quality is not None and second_quality[0] > first_quality[0] and \
                second_quality[1] <= max(first_quality[1], 2 * cfg.violation_tolerance)
            if not better:
                self._restore(first)
            kept = "the restart's" if better else "the first"
            second = "collapsed" if collapsed else \
                f"{100 * second_quality[0]:.1f} % of S, {100 * second_quality[1]:.2f} % of C violating"
            self.record_event(self.step_count, "choice", float(first_quality[0]), f"kept {kept} network",
                              f"kept {kept} network: the first candidate's C held {100 * first_quality[0]:.1f} % of S "
                              f"({100 * first_quality[1]:.2f} % of C violating), the restart's {second}")
        final = float(np.mean(self._recent)) if self._recent else 1.0
        if final <= cfg.collapse_fraction:
            self.record_event(
                self.step_count, "unresolved", final, "none left",
                f"training ended with C holding {100 * final:.1f} % of S's samples after {len(self.history.restarts)} "
                "restart(s): either the viability kernel of S is that small, or training collapsed. Try a lower --lr "
                "or --lambda-feas, a larger --init-iterations, or check that h and X are scaled alike along every state",
            )
        return self.barrier

    def _restart_left(self) -> bool:
        return len(self.history.restarts) < self.config.collapse_restarts

    def _restart(self, kind: str, fraction: float, what: str, keep: str = "") -> None:
        """Record a restart (the ladder: lr x restart_lr_factor, from the second on lambda_feas too) and reset."""
        cfg = self.config
        step, old_lr, old_feas = self.step_count, self.lr, self.lambda_feas
        self.lr *= cfg.restart_lr_factor
        if self.history.restarts:
            # A ladder: the first restart lowers the learning rate only (what pendulum_lqr needs: with
            # lambda_feas lowered too its loop did not certify in 6 rounds); a second one lowers the
            # feasibility weight too (the Dubins car: a lower lr alone keeps C small, see docs/training.md).
            self.lambda_feas *= cfg.restart_feas_factor
        old_homotopy = self.homotopy
        if kind == "dip":
            self.homotopy = max(self.homotopy, cfg.dip_homotopy)
        self.history.restarts.append([step, self.lr])
        feas = f" and lambda_feas {old_feas:.3g} -> {self.lambda_feas:.3g}" if self.lambda_feas != old_feas else ""
        feas += f", input homotopy {old_homotopy:g} -> {self.homotopy:g}" if self.homotopy != old_homotopy else ""
        remedy = (f"restart {len(self.history.restarts)} of {cfg.collapse_restarts} from a fresh network with "
                  f"lr {old_lr:.3g} -> {self.lr:.3g}{feas}{keep}")
        self.record_event(step, kind, fraction, remedy, f"{what}: {remedy}")
        self._reset_network()

    _STATE = ("barrier", "params", "optimizer", "eps_ub", "eps_first", "eps_lb", "_violations", "step_count", "rng",
              "generator", "history", "_recent", "lr", "lambda_feas", "homotopy", "attack")

    def _snapshot(self) -> dict:
        """What a training run changes (references: a reset replaces these objects, it never mutates them)."""
        return {name: getattr(self, name) for name in self._STATE}

    def _restore(self, state: dict) -> None:
        restarts, collapses = self.history.restarts, self.history.collapses
        for name, value in state.items():
            setattr(self, name, value)
        self.history.restarts, self.history.collapses = restarts, collapses  # the record of every attempt stays

    def quality(self, count: int = 20_000) -> tuple[float, float]:
        """(C's share of S, the share of C with c < 0) on the pool's first ``count`` samples, uniform in S."""
        total = min(count, len(self.pool))
        n_in = n_violating = 0
        for chunk in torch.split(torch.arange(total), 4096):
            c, h_theta = self.barrier.condition_torch(*self.pool.take(chunk))
            inside = h_theta >= 0
            n_in += int(inside.sum())
            n_violating += int((inside & (c < 0)).sum())
        return n_in / max(total, 1), n_violating / max(n_in, 1)

    def _run_phases(self, progress) -> float | None:
        """Run every phase; return C's fraction of S (early) when C collapsed and a restart is left, else None.

        A collapse is ``collapse_steps`` consecutive steps with C holding at most ``collapse_fraction`` of S's
        samples (an exactly empty C is the special case the first version of this check knew); as many steps
        at most ``dip_fraction`` are a dip (``self._dip``: their mean), which ``run`` answers after the phases.
        """
        cfg = self.config
        total = sum(n for _, n in self.phases())
        done = 0
        low: deque = deque(maxlen=cfg.collapse_steps)
        dip: deque = deque(maxlen=cfg.collapse_steps)
        self._dip = None
        self._recent: deque = deque(maxlen=20)  # C's fraction of S over the last steps, for the end-of-run check
        can_restart = self._restart_left()
        for phase, count in self.phases():
            for _ in range(count):
                self.set_lr(done / max(total - 1, 1))
                info = self.step(phase)
                done += 1
                if progress is not None:
                    progress(done, total, {"phase": phase, **info})
                fraction = info["volume_fraction"]
                self._recent.append(fraction)
                for window, limit in ((low, cfg.collapse_fraction), (dip, cfg.dip_fraction)):
                    if fraction <= limit:
                        window.append(fraction)  # consecutive steps at most the limit
                    else:
                        window.clear()
                if phase == "feasibility":
                    continue
                if can_restart and len(low) >= cfg.collapse_steps:
                    return float(np.mean(low))
                if self._dip is None and len(dip) >= cfg.collapse_steps:
                    self._dip = float(np.mean(dip))
        return None

    def record_event(self, step: int, kind: str, fraction: float, remedy: str, message: str) -> None:
        """Record a collapse (or shrinking) of C in the history and say it on stderr."""
        self.history.collapses.append({"step": int(step), "kind": kind, "volume_fraction": float(fraction),
                                       "remedy": remedy, "message": message})
        if self.say is not None:
            self.say(f"pcbf-train: {self.system.name}: {message}")

    def _end_block(self) -> None:
        """Judge the fine-tune that just ended (the loop calls add_hard_points before each one).

        A fine-tune that ends with C below ``shrink_factor`` times what it started with, or below that
        times C at the start of the first fine-tune (or of the last event), or below ``collapse_fraction``
        of S, counts as shrinking C: the feasibility-first steps buy feasibility
        with volume.  The remedy is a larger volume weight for the next fine-tunes (times
        ``shrink_volume_boost``, at most three times), recorded in the history and in ``adapted()``.
        """
        block, self._block = self._block, None
        cfg = self.config
        if not block or len(block) < 20:
            return
        start, end = float(np.mean(block[:5])), float(np.mean(block[-20:]))
        if self._block_start is None:
            self._block_start = start  # C when the first fine-tune began: fine-tunes that keep shrinking C add up
        reference = self._block_start
        if end >= cfg.shrink_factor * start and end >= cfg.shrink_factor * reference and end > cfg.collapse_fraction:
            return
        self._block_start = end  # the next event needs another drop by shrink_factor
        if end < cfg.shrink_factor * start:
            what = f"a fine-tune shrank C from {100 * start:.1f} % to {100 * end:.1f} % of S's samples"
        elif end >= cfg.shrink_factor * reference:  # neither drop: C is small (at most collapse_fraction of S)
            what = (f"C holds {100 * end:.1f} % of S's samples after a fine-tune (at most {100 * cfg.collapse_fraction:g} %): "
                    "it collapsed or the kernel is that small")
        else:
            what = f"the fine-tunes keep shrinking C: from {100 * reference:.1f} % to {100 * end:.1f} % of S's samples"
        if self._boosts < 3 and cfg.shrink_volume_boost > 1:
            self._boosts += 1
            old = self.final_volume_weight
            self.final_volume_weight *= cfg.shrink_volume_boost
            remedy = f"fine-tune volume weight {old:.3g} -> {self.final_volume_weight:.3g}"
            self.record_event(self.step_count, "shrink", end, remedy, f"{what}: {remedy}")
        else:
            self.record_event(self.step_count, "shrink", end, "none left",
                                 f"{what}, and the volume weight was raised three times already. Try more training "
                                 "(--iterations), a lower --lambda-feas, or a larger --hard-exit-weight")

    def _reset_network(self) -> None:
        """A fresh network, optimizer and generators from the seed (the pool and the hard set stay).

        The k-th restart's network is drawn from torch's generator seeded with ``seed + 1000 k``: the seed's own
        network collapsed once and, at a lower learning rate, often collapses again (pendulum_lqr seeds 1 and 3
        did at steps 58 and 72; from a new draw both trained at 90.8 and 91.9 % of the kernel, see docs/training.md).
        """
        self.rng, self.generator = seed_everything(self.config.seed)
        torch.manual_seed(self.config.seed + 1000 * len(self.history.restarts))
        self._start_network(make_barrier(self.system, self.config))
        self.attack = self._new_attack(len(self.history.restarts))
        self.history = History(restarts=self.history.restarts, collapses=self.history.collapses)  # curves of the run that counts


def train(
    system: ControlAffineSystem,
    config: TrainConfig | None = None,
    hard_set: np.ndarray | None = None,
    progress: Callable[[int, int, dict], None] | None = None,
) -> tuple[NeuralBarrier, History]:
    """Train a PCBF for a system; returns the barrier and its history."""
    trainer = Trainer(system, config or TrainConfig(), hard_set=hard_set)
    trainer.run(progress)
    return trainer.barrier, trainer.history
