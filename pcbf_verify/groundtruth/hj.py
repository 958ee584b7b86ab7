"""Hamilton-Jacobi viability kernels (optional extra ``hj``: hj-reachability on JAX), cached by system fingerprint."""

from __future__ import annotations

import hashlib
import importlib.metadata
import io
import json
import math
import os
import re
import sys
import time
import warnings
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
from tqdm import tqdm

from pcbf_verify.checkpoint import atomic_write_bytes
from pcbf_verify.errors import InputError
from pcbf_verify.graph import Program
from pcbf_verify.groundtruth.grid import (
    DEFAULT_MARGIN,
    GroundTruth,
    GroundTruthError,
    check_resolution,
    grid_axes,
    grid_domain,
    indicator_value,
    mesh_points,
)
from pcbf_verify.systems.base import ControlAffineSystem
from pcbf_verify.terminal import show_progress

# ----------------------------------------------------------------------------------------------------------------
# Hamilton-Jacobi ground truth (optional extra)
# ----------------------------------------------------------------------------------------------------------------


# Bumped whenever the HJ set-up changes in a way that changes the result, so old cache files are not reused.
HJ_ALGORITHM_VERSION = 1


def hj_available() -> bool:
    """True when the optional extra 'hj' (hj-reachability and jax) imports."""
    try:
        import_hj()
    except GroundTruthError:
        return False
    return True


def import_hj():
    try:
        import hj_reachability as hj
        import jax
        import jax.numpy as jnp
    except Exception as exc:  # ImportError, or a broken jaxlib raising anything at import
        raise GroundTruthError(
            "Hamilton-Jacobi ground truth needs the optional extra 'hj': pip install 'pcbf-verify[hj]' "
            f"(hj-reachability and jax); importing it failed: {exc}"
        ) from None
    return jax, jnp, hj


class JaxBackend:
    """jax.numpy arithmetic for :meth:`pcbf_verify.graph.Program.run` on one state (traceable)."""

    def __init__(self, jnp):
        self.jnp = jnp
        j = jnp
        self._unary = {
            "neg": j.negative,
            "sq": j.square,
            "twice": lambda a: 2.0 * a,
            "sqrt": j.sqrt,
            "sin": j.sin,
            "cos": j.cos,
            "tan": j.tan,
            "exp": j.exp,
            "log": j.log,
            "tanh": j.tanh,
            "fabs": j.abs,
            "inv": lambda a: 1.0 / a,
            "log1p": j.log1p,
            "expm1": j.expm1,
            "assign": lambda a: a,
        }
        self._binary = {
            "add": j.add,
            "sub": j.subtract,
            "mul": j.multiply,
            "div": j.divide,
            "fmin": j.minimum,
            "fmax": j.maximum,
            "constpow": j.power,
            "pow": j.power,
        }

    def const(self, value: float, batch: Any) -> Any:
        return self.jnp.asarray(value, dtype=self.jnp.float64)

    def unary(self, name: str, a: Any) -> Any:
        return self._unary[name](a)

    def binary(self, name: str, a: Any, b: Any, b_const: float | None) -> Any:
        return self._binary[name](a, b)


def jax_dynamics(system: ControlAffineSystem, jnp=None) -> tuple[Callable, Callable]:
    """f(state) -> (n,) and g(state) -> (n, m) as traceable jax.numpy functions of one state (n,)."""
    if jnp is None:
        jnp = import_hj()[1]
    program: Program = system.program
    n, m = system.n, system.m
    backend = JaxBackend(jnp)

    def run(state):
        return program.run(backend, [[state[i] for i in range(n)]], None)

    def f(state):
        return jnp.stack(run(state)[0])

    def g(state):
        # Dense outputs list their entries column by column.
        return jnp.stack(run(state)[1]).reshape(m, n).T

    return f, g


def _hj_dynamics(system: ControlAffineSystem, jnp, hj, disturbance: tuple | None = None):
    f, g = jax_dynamics(system, jnp)
    lo = jnp.asarray(system.inputs.lo, dtype=jnp.float64)
    hi = jnp.asarray(system.inputs.hi, dtype=jnp.float64)
    n = system.n
    if disturbance is None:  # hj needs some disturbance space: one of width 0
        d_space, d_jacobian = hj.sets.Box(jnp.zeros(1), jnp.zeros(1)), jnp.zeros((n, 1))
    else:  # x' = f + g u + d with |d_i| <= disturbance[i], d against the controller
        bound = jnp.asarray(disturbance, dtype=jnp.float64)
        d_space, d_jacobian = hj.sets.Box(-bound, bound), jnp.eye(n, dtype=jnp.float64)

    class _Dynamics(hj.ControlAndDisturbanceAffineDynamics):
        """x' = f(x) + g(x) u (+ d), u in a box, the controller keeps the value up, the disturbance pulls it down."""

        def __init__(self):
            super().__init__(
                control_mode="max",
                disturbance_mode="min",
                control_space=hj.sets.Box(lo, hi),
                disturbance_space=d_space,
            )

        def open_loop_dynamics(self, state, time):
            return f(state)

        def control_jacobian(self, state, time):
            return g(state)

        def disturbance_jacobian(self, state, time):
            return d_jacobian

    return _Dynamics()


def default_cache_dir() -> Path:
    """``$PCBF_VERIFY_CACHE/hj`` if set, else ``$XDG_CACHE_HOME/pcbf-verify/hj``, else ``~/.cache/pcbf-verify/hj``."""
    if os.environ.get("PCBF_VERIFY_CACHE"):
        return Path(os.environ["PCBF_VERIFY_CACHE"]) / "hj"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pcbf-verify" / "hj"


def _target_values(system: ControlAffineSystem, target: str, axes, lo, hi, resolution, periodic) -> np.ndarray:
    """l(x) on the closed grid: >= 0 exactly on the set whose kernel is wanted."""
    if target == "h":
        values = system.h_values(mesh_points(axes))
        return values.reshape(tuple(len(a) for a in axes))
    return indicator_value(system.in_true_safe_set, lo, hi, resolution, periodic)


def _hj_version() -> str:
    try:
        return importlib.metadata.version("hj-reachability")
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


@dataclass(frozen=True)
class HJSettings:
    """What an HJ kernel depends on besides the system (and so what its cache key holds)."""

    resolution: Any = (241, 241)  # nodes per axis: one int or one per state
    time_horizon: float = 50.0  # the longest backward time
    tolerance: float = 1e-4  # converged when V changes less than this over a chunk
    check_interval: float = 0.25  # seconds of backward time per chunk
    target: str = "safe_set"  # l: "safe_set" (signed distance to the true safe set) or "h"
    accuracy: str = "very_high"  # hj-reachability's SolverSettings.with_accuracy
    margin: float = DEFAULT_MARGIN  # grid padding beyond the safe-set box
    # An additive disturbance x' = f + g u + d, |d_i| <= disturbance[i] (one bound per state, or one for all), that
    # works against the controller: the robust viability kernel.  None (or all zero): none.
    disturbance: Any = None


def _settings(system, resolution, options: dict) -> HJSettings:
    """The settings of a solve for ``system`` (its disturbance bound as one float per state, or None)."""
    known = [f.name for f in fields(HJSettings) if f.name != "resolution"]
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise InputError(f"unknown HJ settings {unknown} (known: {known})")
    st = HJSettings(resolution=resolution, **options)
    return replace(st, disturbance=_disturbance(system, st.disturbance))


def _disturbance(system, disturbance) -> tuple | None:
    """The disturbance bound per state as floats, None when there is none; InputError when it is not a bound."""
    if disturbance is None:
        return None
    values = [disturbance] if isinstance(disturbance, (int, float)) else list(disturbance)
    if len(values) == 1:
        values = values * system.n
    if len(values) != system.n or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0 for v in values
    ):
        raise InputError(f"disturbance must be one bound >= 0 or {system.n} of them (one per state), got {disturbance!r}")
    return tuple(float(v) for v in values) if any(values) else None


def hj_unsupported(system) -> str | None:
    """Why an HJ kernel cannot be computed for this system (the end of a sentence), or None when it can."""
    if system.n not in (2, 3):
        return (f"is for 2-D or 3-D systems; '{system.name}' has {system.n} states "
                "(a grid in more dimensions does not fit in memory)")
    if not system.inputs.is_box:
        return (f"needs a box input set; '{system.name}' has a polytope U with {len(system.inputs.vertices)} "
                "vertices (hj-reachability optimizes the control over a box)")
    return None


def _hj_setup(system, st: HJSettings):
    """Validate the HJ settings; returns (resolution, lo, hi, periodic, cache key)."""
    resolution, time_horizon, tolerance, check_interval = st.resolution, st.time_horizon, st.tolerance, st.check_interval
    target, accuracy, margin = st.target, st.accuracy, st.margin
    why = hj_unsupported(system)
    if why is not None:
        raise GroundTruthError(f"HJ ground truth {why}")
    if target not in ("safe_set", "h"):
        raise InputError(f"target must be 'safe_set' or 'h', got {target!r}")
    if accuracy not in ("low", "medium", "high", "very_high"):
        raise InputError(f"accuracy must be low, medium, high or very_high, got {accuracy!r}")
    numbers = (time_horizon, check_interval, tolerance, margin)
    if (
        not all(isinstance(v, (int, float)) and math.isfinite(v) for v in numbers)
        or min(numbers[:3]) <= 0
        or margin < 0
    ):
        raise InputError("time_horizon, check_interval and tolerance must be positive and finite, margin >= 0")
    res = check_resolution(system, resolution)
    lo, hi = grid_domain(system, margin)
    periodic = tuple(system.periodic)
    settings_key = {
        "algorithm": HJ_ALGORITHM_VERSION,
        "fingerprint": system.fingerprint,
        "resolution": list(res),
        "lo": [float(v).hex() for v in lo],
        "hi": [float(v).hex() for v in hi],
        "periodic": list(periodic),
        "target": target,
        "accuracy": accuracy,
        "time_horizon": float(time_horizon),
        "tolerance": float(tolerance),
        "check_interval": float(check_interval),
        "hj_reachability": _hj_version(),
    }
    if st.disturbance is not None:  # only then: the keys of the kernels without one stay as they were
        settings_key["disturbance"] = [float(v).hex() for v in st.disturbance]
    key = hashlib.sha256(json.dumps(settings_key, sort_keys=True).encode()).hexdigest()
    return res, lo, hi, periodic, key


def _cache_file(system: ControlAffineSystem, key: str, cache_dir) -> Path:
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    safe_name = re.sub(r"[^A-Za-z0-9_.-]", "_", system.name) or "system"
    return folder / f"{safe_name}-{key[:24]}.npz"


def hj_cache_file(
    system: ControlAffineSystem, resolution=(241, 241), cache_dir: str | os.PathLike | None = None, **options
) -> Path:
    """The cache file hj_ground_truth reads and writes for these arguments (it need not exist).

    ``options`` are the other fields of HJSettings (time_horizon, tolerance, check_interval, target, accuracy, margin).
    """
    key = _hj_setup(system, _settings(system, resolution, options))[-1]
    return _cache_file(system, key, cache_dir)


def hj_ground_truth(
    system: ControlAffineSystem,
    resolution=(241, 241),
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
    progress: bool | None = None,
    announce: Callable[[str], None] | None = None,
    **options,
) -> GroundTruth:
    """The viability kernel of the safe set by HJ reachability on a grid, read from or written to the disk cache.

    Solves V_t + max_u dV·(f + g u) = 0 backward in time from V = l with V <- min(V, l)
    after every step (hj-reachability), in chunks of ``check_interval`` seconds, until the
    largest change of V over a chunk, on the kernel and a band around it, is below
    ``tolerance`` (units of l) or ``time_horizon`` is reached (then ``info["converged"]`` is
    False and a warning is issued).  ``target="safe_set"`` takes l as the signed distance to the
    true safe set (the box or union the system was written from, as the analytic kernels are);
    ``target="h"`` takes l = h.  ``options`` are those fields of HJSettings (and ``accuracy``,
    ``margin``); ``disturbance`` (one bound per state) solves for the robust kernel of x' = f + g u + d,
    |d_i| <= disturbance[i], the states kept safe whatever the disturbance does.  ``announce(line)`` is
    told, before a solve (not on a cache hit), what is being
    computed: a solve takes seconds (2-D, about 120 nodes per axis) to minutes.
    """
    st = _settings(system, resolution, options)
    res, lo, hi, periodic, key = _hj_setup(system, st)
    jax, _, _ = import_hj()
    cache_path = None
    if use_cache:
        cache_path = _cache_file(system, key, cache_dir)
        cached = _read_cache(cache_path, key, system, periodic)
        if cached is not None:
            cached.info.setdefault("time_horizon", float(st.time_horizon))  # files written before it was stored
            return cached
    if announce is not None:
        where = f"; it will be cached in {cache_path.parent}" if cache_path is not None else ""
        announce(
            f"computing the viability kernel of '{system.name}' by HJ reachability on a {'x'.join(map(str, res))} grid "
            f"(not in the cache{where}; this takes a while)"
        )
    _check_steps(system, st, lo, hi, res, periodic)  # before the solve: hj's steps cannot be interrupted
    jax.config.update("jax_enable_x64", True)  # ground truth in float64; hj's grids inherit the dtype
    axes = grid_axes(lo, hi, res, periodic)
    l_closed = _target_values(system, st.target, axes, lo, hi, res, periodic)
    # hj's periodic axes are open: drop the repeated closing slice.
    l_open = l_closed[tuple(slice(0, -1) if p else slice(None) for p in periodic)]
    start = time.perf_counter()
    values, t, changes, converged = _solve(system, st, l_open, lo, hi, res, periodic, _show_progress(progress))
    seconds = time.perf_counter() - start
    if not converged:
        warnings.warn(
            f"HJ kernel of '{system.name}' did not converge within {st.time_horizon:g} s of backward time "
            f"(last change {changes[-1]:.2e} > tolerance {st.tolerance:.1e}); the grid holds the finite-horizon value",
            RuntimeWarning,
            stacklevel=2,
        )
    v_closed = np.asarray(values, dtype=float)
    for i, p in enumerate(periodic):
        if p:
            v_closed = np.concatenate([v_closed, np.take(v_closed, [0], axis=i)], axis=i)
    info = {
        "cache_key": key,
        "converged": converged,
        "backward_time": -t,
        "time_horizon": float(st.time_horizon),
        "check_interval": float(st.check_interval),
        "chunks": len(changes),
        "last_change": changes[-1] if changes else 0.0,
        "tolerance": float(st.tolerance),
        "target": st.target,
        "accuracy": st.accuracy,
        "disturbance": None if st.disturbance is None else list(st.disturbance),
        "seconds": seconds,
        "from_cache": False,
        "hj_reachability": _hj_version(),
        "jax": getattr(jax, "__version__", "?"),
    }
    gt = GroundTruth(axes=axes, values=v_closed, source="hj", periodic=periodic, system=system.name,
                     fingerprint=system.fingerprint, info=info)
    if cache_path is not None:
        _write_cache(cache_path, gt)
    return gt


MAX_HJ_STEPS = 10_000_000  # CFL steps over the horizon, estimated: the catalog's solves need under 10^5


def _check_steps(system, st: HJSettings, lo, hi, res, periodic) -> None:
    """Refuse a solve whose time steps would never end: hj-reachability steps at the CFL limit, so a huge
    disturbance (or dynamics that are huge or not finite on the grid) means ~1/dt steps inside one call that
    cannot be interrupted (measured: --disturbance 1e308 ran for 15 minutes without returning).

    The estimate is the horizon times max over nodes of sum_i (|f_i| + sum_j |g_ij| max|u_j| + D_i) / dx_i,
    on at most 33 nodes per axis (an estimate of the steps, never a bound used by the solve).
    """
    coarse = tuple(np.linspace(a, b, min(int(r), 33)) for a, b, r in zip(lo, hi, res))
    values = system.evaluate(mesh_points(coarse))
    u_max = np.maximum(np.abs(np.asarray(system.inputs.lo, dtype=float)), np.abs(np.asarray(system.inputs.hi, dtype=float)))
    disturbance = np.zeros(system.n) if st.disturbance is None else np.asarray(st.disturbance, dtype=float)
    speed = np.abs(values["f"]) + np.abs(values["g"]) @ u_max + disturbance
    dx = (np.asarray(hi) - np.asarray(lo)) / np.array([r if p else r - 1 for r, p in zip(res, periodic)], dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        steps = float(np.max(np.sum(speed / dx, axis=1))) * float(st.time_horizon)
    if not math.isfinite(steps) or steps > MAX_HJ_STEPS:
        d = "" if st.disturbance is None else f" with the disturbance bound {list(st.disturbance)}"
        raise InputError(f"HJ kernel of '{system.name}'{d} on {'x'.join(map(str, res))} nodes would take about "
                         f"{steps:.3g} time steps (more than {MAX_HJ_STEPS:.0e}: the speeds |f + g u + d| are "
                         "huge or not finite on the grid); use a smaller disturbance or a coarser grid")


def _solve(system, st: HJSettings, l_open: np.ndarray, lo, hi, res, periodic, show: bool):
    """Step V backward in chunks of check_interval until it changes less than tolerance; (V, t, changes, converged).

    (Its parameters are the settings and the grid (lo, hi, res, periodic) the caller has built and checked, as they are.)
    """
    _, jnp, hj = import_hj()
    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.asarray(lo), jnp.asarray(hi)),
        res,
        periodic_dims=tuple(i for i, p in enumerate(periodic) if p),
    )
    l_jax = jnp.asarray(l_open, dtype=jnp.float64)
    # V <- min(V, l) makes it the viability kernel.  The floor at min(l) changes no sign (it is negative) but keeps
    # hj's edge extrapolation from feeding ever lower values back in where the flow enters the grid, which
    # otherwise diverges (observed on the inverted pendulum).
    floor = float(np.min(l_open))
    settings = hj.SolverSettings.with_accuracy(
        st.accuracy, value_postprocessor=lambda t, v: jnp.maximum(jnp.minimum(v, l_jax), floor)
    )
    dynamics = _hj_dynamics(system, jnp, hj, st.disturbance)
    values, t, changes = l_jax, 0.0, []
    chunks = int(math.ceil(st.time_horizon / st.check_interval))
    bar = tqdm(total=chunks, desc=f"HJ {system.name} {'x'.join(map(str, res))}", file=sys.stderr, leave=False) \
        if show else None
    try:
        for _ in range(chunks):
            target_time = t - st.check_interval
            new = hj.step(settings, dynamics, grid, t, values, target_time, progress_bar=False)
            # Only where V is above half the floor: deep in the unsafe region V keeps wiggling at the 1e-4 level
            # (edge extrapolation against the floor) without ever moving the kernel's boundary.
            change = float(jnp.max(jnp.where(new > 0.5 * floor, jnp.abs(new - values), 0.0)))
            values, t = new, target_time
            changes.append(change)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(change=f"{change:.1e}")
            if not math.isfinite(change):
                raise GroundTruthError(
                    f"HJ solve for '{system.name}' diverged (non-finite values at t = {t:g}); "
                    "try a finer grid or accuracy='medium'"
                )
            if change < st.tolerance:
                return values, t, changes, True
    finally:
        if bar is not None:
            bar.close()
    return values, t, changes, False


def _show_progress(progress: bool | None) -> bool:
    return bool(progress) if progress is not None else show_progress()


def _write_cache(path: Path, gt: GroundTruth) -> None:
    """Save atomically; a cache that cannot be written only costs a recomputation next time."""
    meta = json.dumps(
        {"info": gt.info, "periodic": list(gt.periodic), "system": gt.system, "fingerprint": gt.fingerprint}
    )
    arrays = {f"axis_{i}": a for i, a in enumerate(gt.axes)}

    def writer(handle):
        buffer = io.BytesIO()
        np.savez(buffer, values=gt.values, meta=np.array(meta), **arrays)
        handle.write(buffer.getvalue())

    try:
        atomic_write_bytes(path, writer)
    except OSError as exc:
        warnings.warn(f"could not write the HJ cache file {path}: {exc}", RuntimeWarning, stacklevel=3)


def _read_cache(path: Path, key: str, system: ControlAffineSystem, periodic) -> GroundTruth | None:
    """The cached ground truth if the file exists, is intact and was made with exactly these settings."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            axes = tuple(np.array(data[f"axis_{i}"]) for i in range(system.n))
            values = np.array(data["values"])
        info = dict(meta["info"])
        if info.get("cache_key") != key or meta.get("fingerprint") != system.fingerprint:
            return None
        if tuple(meta["periodic"]) != tuple(periodic) or not np.all(np.isfinite(values)):
            raise ValueError("inconsistent contents")
        info["from_cache"] = True
        info["cache_file"] = str(path)
        return GroundTruth(
            axes=axes,
            values=values,
            source="hj",
            periodic=periodic,
            system=meta.get("system", system.name),
            fingerprint=system.fingerprint,
            info=info,
        )
    except Exception as exc:  # a damaged cache file is recomputed, never fatal
        warnings.warn(f"ignoring the damaged HJ cache file {path} ({exc}); recomputing", RuntimeWarning, stacklevel=3)
        return None
