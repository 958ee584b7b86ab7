"""Systems: the ControlAffineSystem class and the catalog, one file per system."""

from __future__ import annotations

import importlib
import inspect
import re

import numpy as np

from pcbf_verify.errors import InputError
from pcbf_verify.systems.base import ControlAffineSystem, InputPolytope, box_constraints, soft_max, soft_min
from pcbf_verify.systems.double_integrator import double_integrator
from pcbf_verify.systems.dubins_car import dubins_car
from pcbf_verify.systems.inverted_pendulum import inverted_pendulum
from pcbf_verify.systems.pendulum_lqr import pendulum_lqr
from pcbf_verify.systems.planar_quadrotor import planar_quadrotor
from pcbf_verify.systems.quadrotor import quadrotor

CATALOG = {
    "double_integrator": double_integrator,
    "inverted_pendulum": inverted_pendulum,
    "pendulum_lqr": pendulum_lqr,
    "quadrotor": quadrotor,
    "dubins_car": dubins_car,
    "planar_quadrotor": planar_quadrotor,
}

__all__ = [
    "CATALOG",
    "ControlAffineSystem",
    "InputPolytope",
    "box_constraints",
    "get_system",
    "soft_max",
    "soft_min",
]


def _one_line(exc: BaseException) -> str:
    """Return an exception's message on one line (CasADi and import errors span several)."""
    text = " ".join(str(exc).split())
    # CasADi prefixes its reason with a chain of source locations; the reason is after the last.  Only the
    # tail is searched: the pattern backtracks quadratically on a long token (a 10^5-character parameter
    # string from a model file took seconds), and the reason is at the end.
    if "casadi/core/" in text:
        text = re.split(r"\S*casadi/core/\S+:\d+:", text[-4000:])[-1].strip() or text
    return text[:300] if text else type(exc).__name__


def get_system(reference: str, params: dict | None = None) -> ControlAffineSystem:
    """Build a system from a catalog name or ``package.module:function`` with keyword parameters."""
    if params is not None and not isinstance(params, dict):
        raise InputError(f"system parameters must be a dict, got {type(params).__name__}")
    params = dict(params or {})
    if not isinstance(reference, str) or not reference:
        raise InputError("system reference must be a non-empty string")
    if ":" in reference:
        module_name, _, func_name = reference.partition(":")
        if not module_name or not func_name.isidentifier():
            raise InputError(f"system reference '{reference}' must look like package.module:function")
        try:
            module = importlib.import_module(module_name)
        except (Exception, SystemExit) as exc:  # an import can fail in any way (even sys.exit()); the user gets one line
            raise InputError(f"cannot import module '{module_name}' for system '{reference}': "
                             f"{_one_line(exc) if not isinstance(exc, SystemExit) else f'it called sys.exit({exc.code!r})'}") from None
        factory = getattr(module, func_name, None)
        if factory is None or not callable(factory):
            raise InputError(f"module '{module_name}' has no function '{func_name}'")
    elif reference in CATALOG:
        factory = CATALOG[reference]
    else:
        raise InputError(f"unknown system '{reference}'; catalog: {', '.join(CATALOG)}; or use package.module:function")
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # some builtins have no signature; the call below still checks
        signature = None
    if signature is not None:
        try:
            signature.bind(**params)
        except TypeError as exc:
            raise InputError(f"bad parameters for system '{reference}': {_one_line(exc)}") from None
    try:
        system = factory(**params)
    except (Exception, SystemExit) as exc:  # SystemExit: a factory that calls sys.exit() must not end the command
        reason = _one_line(exc) if not isinstance(exc, SystemExit) else f"it called sys.exit({exc.code!r})"
        raise InputError(f"system '{reference}' failed to build: {reason}") from None
    if not isinstance(system, ControlAffineSystem):
        raise InputError(f"'{reference}' returned {type(system).__name__}, not a ControlAffineSystem")
    try:
        # Flatten the expressions now: a free symbol or an operation the evaluators do not
        # support is a mistake in the system, reported here rather than deep inside training.
        _ = system.program
    except Exception as exc:
        raise InputError(f"system '{reference}' cannot be evaluated: {_one_line(exc)}") from None
    _check_params(reference, system.params, signature)
    _probe(reference, system)
    if system.reference != reference:
        object.__setattr__(system, "reference", reference)
    return system


PARAM_TYPES = (str, int, float, bool, type(None), np.number, np.bool_, np.str_)  # numpy scalars are stored as Python's


def _check_params(reference: str, params, signature) -> None:
    """The system's ``params`` rebuild it: plain values, each an argument its function takes (docs/systems.md).

    A model file stores them and the loader calls the function with them again, so a system that records
    anything else would be trained and saved, and then refused by every command that loads the file.
    """
    if not isinstance(params, dict):
        raise InputError(f"system '{reference}': params must be a dict of its function's arguments, "
                         f"not {type(params).__name__}")
    for key, value in params.items():
        if not isinstance(key, str) or not isinstance(value, PARAM_TYPES):
            raise InputError(f"system '{reference}': params[{key!r}] is {type(value).__name__}; params hold "
                             "plain numbers and strings (the model file stores them)")
    if signature is not None:
        try:
            signature.bind(**params)
        except TypeError as exc:
            raise InputError(f"system '{reference}' records params {sorted(params)} that its function does not take "
                             f"({_one_line(exc)}); params must name every argument, and only those, so that the model "
                             "file can rebuild the system") from None


def _probe(reference: str, system: ControlAffineSystem) -> None:
    """Evaluate the system at a few points of X: non-finite f, g, h, grad h, or a broken indicator, is refused now.

    Without it, NaN dynamics train a network of NaN weights (written, then refused by the loader) or an
    HJ kernel of nothing; an indicator (true_safe, kernel) that raises or returns the wrong shape would
    end the certification run with a traceback after all its work.
    """
    rng = np.random.default_rng(0)
    points = np.vstack([(system.lo + system.hi) / 2, system.lo + (system.hi - system.lo) * rng.random((15, system.n))])
    try:
        values = system.evaluate(points)
    except Exception as exc:  # noqa: BLE001 - a user system can fail in any way; one line
        raise InputError(f"system '{reference}' cannot be evaluated: {_one_line(exc)}") from None
    for name in ("f", "g", "h", "grad_h"):
        bad = ~np.isfinite(values[name].reshape(len(points), -1)).all(axis=1)
        if bad.any():
            at = np.array2string(points[int(np.argmax(bad))], precision=4, separator=", ")
            raise InputError(f"system '{reference}': {name} is not finite (NaN or inf) at x = {at} in X; "
                             "f, g and h must be finite on all of X")
    for what, call in (("true_safe", system.in_true_safe_set), ("kernel", system.in_kernel)):
        if getattr(system, what) is not None:
            call(points)  # raises InputError with one line for an indicator that fails or has the wrong shape
