"""Systems: the ControlAffineSystem class and the catalog, one file per system."""

from __future__ import annotations

import importlib
import inspect
import re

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
        except Exception as exc:  # an import can fail in any way; the user gets one line
            raise InputError(f"cannot import module '{module_name}' for system '{reference}': {_one_line(exc)}") from None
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
    except Exception as exc:
        raise InputError(f"system '{reference}' failed to build: {_one_line(exc)}") from None
    if not isinstance(system, ControlAffineSystem):
        raise InputError(f"'{reference}' returned {type(system).__name__}, not a ControlAffineSystem")
    try:
        # Flatten the expressions now: a free symbol or an operation the evaluators do not
        # support is a mistake in the system, reported here rather than deep inside training.
        _ = system.program
    except Exception as exc:
        raise InputError(f"system '{reference}' cannot be evaluated: {_one_line(exc)}") from None
    if system.reference != reference:
        object.__setattr__(system, "reference", reference)
    return system
