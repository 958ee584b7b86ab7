"""The training configuration (frozen) and the training history (plain lists, stored in the model file)."""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field

from pcbf_verify.ops.network import OUTPUTS

METHODS = ("pareto", "linear")
SAMPLINGS = ("inside", "boundary")
VOLUME_DOMAINS = ("S", "C")
FEASIBILITY_PER = ("S", "C")
VOLUME_UNITS = ("delta", "network")


def _finite(value) -> bool:
    """Whether value is a finite real number (not a bool, a string or None)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class TrainConfig:
    """Training settings as configured (frozen); what training adapts (lr, margin) lives on the Trainer.

    The defaults train the 2-D catalog systems without tuning.
    """

    method: str = "pareto"
    sampling: str = "inside"
    volume_domain: str = "S"  # where L_vol is sampled: all of S (penalizes shrinking C) or C only (the source)
    volume_clamp: float | None = 0.05  # on S: charge min(delta, h + clamp) (None: plain mean delta)
    volume_leak: float = 0.01  # ... plus this times what delta exceeds h + clamp by (a gradient that regrows an empty C)
    volume_units: str = "delta"  # L_vol charges delta = MLP^2 ("delta") or |MLP| ("network", the exit term's units)
    feasibility_per: str = "C"  # L_feas of the linear and Pareto phases per sample of C (the source) or of S; see losses()
    iterations: int = 1500
    init_iterations: int = 300  # linear-combination initialization (the source's first phase)
    final_iterations: int = 100  # feasibility-first finish: ends on the feasible side
    samples: int = 2048
    pool_size: int = 200_000
    boundary_samples: int = 1024
    hidden: tuple = (32, 32)
    activation: str = "tanh"
    # The output layer: "linear" (plain), or "softplus": MLP > 0 everywhere, so delta = MLP^2 has no zero set where
    # C = S would stick.  Measured (docs/training.md, "A positive output layer"): on the 12-state quadrotor 8x fewer
    # violating samples and a larger C; on the double integrator 5/5 seeds certified at 97.6-98.1 %; but the
    # pendulums' loops certify less (pendulum_lqr 0 of 4 seeds), so it is an option, not the default.
    output: str = "linear"
    output_start: float = 0.05  # a softplus output starts at about this value everywhere: C = {h >= 0.0025}
    gamma: float | str = 1.0  # alpha(s) = gamma s; "rate": from the system's rate of h (learner.rate.default_gamma)
    margin: float = 0.005  # training margin m_train > the certified margin, so the proof has slack
    band: float = 0.0  # the condition is trained on {h_theta >= -band}
    exit_weight: float = 1.0  # pushes violating points out of C (see learner.losses)
    hard_exit_weight: float = 0.2  # the same at the hard set (the loop's counterexamples): fix them by raising c first
    lr: float = 1e-2
    init_scale: float = 3.0  # first-layer weights x this at initialization: features sharp enough for C's edge
    # First-layer weights on the states that can never affect h (outside ControlAffineSystem.relevant_states) start
    # at zero: a random start on such a state's drift is a violation no input can offset (docs/training.md, the ring
    # road: 36 % of its kernel with a random start, 96 % from zero).  Every catalog system has all states relevant.
    zero_unreached: bool = True
    output_bias: float = 0.0  # a linear output layer's bias at the start: MLP starts near this everywhere
    lr_final_factor: float = 0.1  # the learning rate decays linearly to lr * this over the run
    lambda_feas: float = 10.0
    lambda_vol: float = 1.0
    beta: float = 1.0
    eps_lb: float = 0.0
    eps_ub: float | None = None  # None: L_vol at the end of initialization, then adapted (no tuning)
    normalize_gradients: bool = True  # min-norm step on unit gradients: neither loss's scale decides it
    eps_adapt: float = 0.02  # per log interval: eps grows by this factor while samples violate, shrinks otherwise
    eps_width: float = 0.2  # eps_lb = (1 - eps_width) * eps_ub when adapting
    violation_tolerance: float = 0.001  # the fraction of violating samples eps adaptation aims at
    eps_cap: float | None = 1.5  # eps_ub never grows above this times its first value (None: unbounded)
    collapse_steps: int = 50  # C holding under collapse_fraction of S's samples this many steps running is a collapse ...
    collapse_fraction: float = 0.05  # ... (before: only an exactly empty C counted) ...
    collapse_restarts: int = 2  # ... and restarts training from a fresh network, at most this often,
    dip_fraction: float = 0.15  # C at most this share of S for collapse_steps steps, not collapsing: a dip. Training
    # then runs to its end, trains a second candidate (a restart, below) and keeps the one with the larger C
    restart_lr_factor: float = 0.3  # with the learning rate times this
    restart_feas_factor: float = 0.1  # and, from the second restart on, the feasibility weight (lambda_feas) times this
    shrink_factor: float = 0.75  # a fine-tune that ends with C below this times its start counts as shrinking ...
    shrink_volume_boost: float = 4.0  # ... and the fine-tune's volume weight grows by this (at most 3 times)
    final_volume_weight: float = 0.05
    # Homotopy on the input bounds: the feasibility loss sees U scaled about its centre by this factor at step 0,
    # falling geometrically to 1 over the first ``homotopy_fraction`` of the iterations (1: off).  A start where C = S
    # is nearly valid, whose boundary then follows the kernel as it grows in (docs/training.md).
    input_homotopy: float = 1.0
    homotopy_fraction: float = 0.5
    # A dip's second candidate (see dip_fraction) trains with the homotopy at least this (1: off): a dip means the
    # start at C = S violated so widely that C fell far below S; with U scaled up at first the start is nearly valid.
    # Measured (docs/training.md, eleventh session): pendulum_lqr seed 2's second candidate 58.1 % of S (55.3 % without),
    # the loop's certificate 91.50 % of the kernel (91.08 %).
    dip_homotopy: float = 2.0
    # The violation search inside training (learner.attack): this many points of C that a random local search
    # drives toward low c each step (0: off), with ``attack_trials`` Gaussian moves of ``attack_scale`` times X's
    # width per point and step, the ``attack_refresh`` share of the least violating redrawn from S each step
    # (docs/training.md, "Focused samples": an option, not a default).
    attack_points: int = 0
    attack_trials: int = 2
    attack_scale: float = 0.02
    attack_refresh: float = 0.1
    attack_weight: float = 0.2  # its term in L_feas: this times the mean hinge over the search's points in C
    attack_exit_weight: float = 0.2  # the exit term there (as at the hard set)
    attack_start: float = 0.5  # the search joins the loss from this share of the iterations on (and in every fine-tune)
    # The system's required states (ControlAffineSystem.required): this many samples of them, held inside C by
    # the hinge max(0, delta - (1 - required_share) h), i.e. h_theta >= required_share * h there, times
    # required_weight, added to L_feas: a constraint like the condition, never traded for volume (docs/training.md,
    # "Required states").  Systems without required states train exactly as before.
    required_samples: int = 512
    required_share: float = 0.1
    required_weight: float = 1.0
    seed: int = 0
    log_every: int = 10

    def __post_init__(self):
        if self.output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}")
        if not _finite(self.output_bias):
            raise ValueError("output_bias must be a finite number")
        if not (_finite(self.output_start) and 0 < self.output_start <= 1):
            raise ValueError("output_start must be a finite number in (0, 1]")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}")
        if self.sampling not in SAMPLINGS:
            raise ValueError(f"sampling must be one of {SAMPLINGS}")
        if self.volume_domain not in VOLUME_DOMAINS:
            raise ValueError(f"volume_domain must be one of {VOLUME_DOMAINS}")
        if self.volume_units not in VOLUME_UNITS:
            raise ValueError(f"volume_units must be one of {VOLUME_UNITS}")
        if self.feasibility_per not in FEASIBILITY_PER:
            raise ValueError(f"feasibility_per must be one of {FEASIBILITY_PER}")
        for name in ("iterations", "samples", "pool_size", "boundary_samples"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive")
        for name in ("init_iterations", "final_iterations"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        if not (self.lr > 0 and (self.gamma == "rate" or (not isinstance(self.gamma, str) and self.gamma > 0))
                and self.margin >= 0 and self.band >= 0 and self.beta > 0):
            raise ValueError("lr, gamma, beta must be > 0 (gamma may be 'rate') and margin, band >= 0")
        if not self.volume_leak >= 0:
            raise ValueError("volume_leak must be >= 0")
        if not (self.exit_weight >= 0 and self.hard_exit_weight >= 0):
            raise ValueError("exit_weight and hard_exit_weight must be >= 0")
        if not self.init_scale > 0:
            raise ValueError("init_scale must be > 0")
        if self.collapse_steps < 1 or self.collapse_restarts < 0 or not 0 < self.restart_lr_factor <= 1:
            raise ValueError("collapse_steps >= 1, collapse_restarts >= 0 and 0 < restart_lr_factor <= 1 are required")
        if not (0 <= self.collapse_fraction <= self.dip_fraction < 1 and 0 < self.restart_feas_factor <= 1):
            raise ValueError("0 <= collapse_fraction <= dip_fraction < 1 and 0 < restart_feas_factor <= 1 are required")
        if not (0 < self.shrink_factor <= 1 and self.shrink_volume_boost >= 1):
            raise ValueError("0 < shrink_factor <= 1 and shrink_volume_boost >= 1 are required")
        if not (self.input_homotopy >= 1 and self.dip_homotopy >= 1 and 0 < self.homotopy_fraction <= 1):
            raise ValueError("input_homotopy and dip_homotopy must be >= 1 and 0 < homotopy_fraction <= 1")
        if not (self.required_samples >= 1 and _finite(self.required_share) and 0 <= self.required_share < 1
                and _finite(self.required_weight) and self.required_weight >= 0):
            raise ValueError("required_samples >= 1, 0 <= required_share < 1 and a finite required_weight >= 0 are required")
        if not (self.attack_points >= 0 and self.attack_trials >= 1 and _finite(self.attack_scale)
                and self.attack_scale > 0 and _finite(self.attack_refresh) and 0 <= self.attack_refresh <= 1
                and _finite(self.attack_start) and 0 <= self.attack_start <= 1 and _finite(self.attack_weight)
                and self.attack_weight >= 0 and _finite(self.attack_exit_weight) and self.attack_exit_weight >= 0):
            raise ValueError("attack_points >= 0, attack_trials >= 1, a finite attack_scale > 0 and "
                             "0 <= attack_refresh, attack_start <= 1 and finite attack weights >= 0 are required")
        if self.eps_cap is not None and not self.eps_cap >= 1:
            raise ValueError("eps_cap must be >= 1 (or None)")
        # Weights and the band of Omega_beta: a negative weight turns the loss it scales around, NaN or inf poisons
        # every step (NaN passes no comparison, so each is written as the condition that must hold).
        if not (_finite(self.lambda_feas) and self.lambda_feas >= 0 and _finite(self.lambda_vol) and self.lambda_vol >= 0):
            raise ValueError(f"lambda_feas and lambda_vol must be finite and >= 0, got {self.lambda_feas!r} and "
                             f"{self.lambda_vol!r}")
        if not _finite(self.eps_lb):  # may be negative: the band's lower edge below beta L_feas
            raise ValueError(f"eps_lb must be a finite number, got {self.eps_lb!r}")
        if self.eps_ub is not None and not (_finite(self.eps_ub) and self.eps_ub >= 0):
            raise ValueError(f"eps_ub must be a finite number >= 0 (or None: adapted), got {self.eps_ub!r}")
        object.__setattr__(self, "hidden", tuple(int(w) for w in self.hidden))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


@dataclass
class History:
    """Training curves (plain lists, stored in the model file)."""

    iteration: list = field(default_factory=list)
    loss_vol: list = field(default_factory=list)
    loss_feas: list = field(default_factory=list)
    region: list = field(default_factory=list)  # -1 below, 0 inside, 1 above Omega_beta; 2 linear; 3 feasibility phase
    lam: list = field(default_factory=list)
    volume_fraction: list = field(default_factory=list)  # fraction of samples of S inside C
    violation_fraction: list = field(default_factory=list)  # fraction of samples of C with c < margin
    seconds: list = field(default_factory=list)
    restarts: list = field(default_factory=list)  # (step, new lr) of each restart after a collapse or a dip of C
    # Every collapse or shrinking of C that training noticed: step, kind, C's fraction of S, remedy and message.
    collapses: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)
