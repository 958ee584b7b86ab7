"""Safety filters that use a barrier (CBF-QP, basic, predictive, HJ) and closed-loop simulation."""

from pcbf_verify.filters.base import FilterResult, Unfiltered
from pcbf_verify.filters.basic import BasicFilter, QuadraticBarrier, lqr_backup, lqr_gain, quadratic_barrier
from pcbf_verify.filters.cbf_qp import CBFQP
from pcbf_verify.filters.hj import GridValueFilter, braking_value, braking_value_grid
from pcbf_verify.filters.lie import barrier_expression, barrier_function, lie_derivatives
from pcbf_verify.filters.predictive import PredictiveFilter
from pcbf_verify.filters.simulate import (
    BangBang,
    RandomVertices,
    SimulationResult,
    closed_loop_experiment,
    lecture_reference,
    sample_in_set,
    simulate,
)

__all__ = [
    "CBFQP",
    "BangBang",
    "BasicFilter",
    "FilterResult",
    "GridValueFilter",
    "PredictiveFilter",
    "QuadraticBarrier",
    "RandomVertices",
    "SimulationResult",
    "Unfiltered",
    "barrier_expression",
    "closed_loop_experiment",
    "barrier_function",
    "braking_value",
    "braking_value_grid",
    "lecture_reference",
    "lie_derivatives",
    "lqr_backup",
    "lqr_gain",
    "quadratic_barrier",
    "sample_in_set",
    "simulate",
]
