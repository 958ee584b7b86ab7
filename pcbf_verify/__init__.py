"""pcbf-verify: learn Pareto control barrier functions under input limits, then certify them."""

from pcbf_verify.barrier import Alpha, NeuralBarrier
from pcbf_verify.checkpoint import LoadedModel, load_model, save_model
from pcbf_verify.errors import InputError
from pcbf_verify.systems import CATALOG, ControlAffineSystem, InputPolytope, get_system

__version__ = "0.1.0"

__all__ = [
    "CATALOG",
    "Alpha",
    "ControlAffineSystem",
    "InputError",
    "InputPolytope",
    "LoadedModel",
    "NeuralBarrier",
    "get_system",
    "load_model",
    "save_model",
]
