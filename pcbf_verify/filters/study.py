"""The closed-loop study of a certified barrier: the CBF-QP, the predictive filter and unfiltered inputs from C.

Simulation evidence, not part of the claim; the certificate's ``closed_loop`` entry is what it returns.
"""

from __future__ import annotations

from pcbf_verify.filters import CBFQP, PredictiveFilter, Unfiltered
from pcbf_verify.filters.base import FilterInputError
from pcbf_verify.filters.figures import plot_closed_loop
from pcbf_verify.filters.simulate import BangBang, initial_states_in_c, lecture_reference, simulate
from pcbf_verify.jsonsafe import json_safe

# ----------------------------------------------------------------------------- closed-loop study


def push_out_reference(system):
    """Return u_des(t, x): the vertex of U that lowers h (the safe set's function) fastest, a desired input that leaves S."""
    import numpy as np

    V = np.asarray(system.inputs.vertices, dtype=float)

    def u_des(t: float, x):
        ev = system.evaluate(np.atleast_2d(x))
        lg = np.einsum("ni,nij->nj", ev["grad_h"], ev["g"])  # L_g h (N, m)
        return V[np.argmin(lg @ V.T, axis=1)]

    return u_des


def closed_loop_study(barrier, count: int = 8, t_final: float = 5.0, seed: int = 0, predictive: bool = True,
                      predictive_count: int = 3, predictive_t_final: float = 2.5, dt: float = 0.02,
                      hold_factor: float = 2.0) -> tuple[dict, list]:
    """Return (the certificate's ``closed_loop`` entry, the SimulationResults) for a barrier's closed loop.

    (The keywords are the study's settings, each with the default the reports use.)

    Initial states uniform in C; desired inputs that leave S (push-out: the vertex lowering h fastest; the
    standard reference of closed_loop_experiment); filters: CBF-QP (closed form for one input), the
    predictive filter (on the first ``predictive_count`` states, push-out only: its IPOPT solves dominate
    the time) and unfiltered u_des.  ``passed`` is True when no CBF-QP trajectory left C.
    """
    import time

    import numpy as np

    started = time.perf_counter()
    system = barrier.system
    rng = np.random.default_rng(seed)
    x0 = initial_states_in_c(barrier, count, rng)
    references = {"push-out": "the vertex of U that lowers h fastest"}
    refs = [("push-out", push_out_reference(system))]
    try:
        refs.append(("lecture", lecture_reference(system)))
        references["lecture"] = "+u_max, -u_max, +u_max for 2 s each, then the stabilizing law"
    except FilterInputError:
        if system.inputs.is_box:
            refs.append(("bang-bang", BangBang(system)))
            references["bang-bang"] = "upper, lower, upper corner of the input box for 2 s each, then 0"
    # The sampled-data CBF-QP for this control period: the plain one meets the condition only at the samples.
    qp = CBFQP(barrier, dt=dt, hold_factor=hold_factor, qp_backend="clarabel")
    runs = []
    for ref_name, ref in refs:
        runs.append(simulate(system, qp, ref, x0, t_final, dt=dt, name=f"cbf_qp/{ref_name}"))
        runs.append(simulate(system, Unfiltered(system), ref, x0, t_final, dt=dt, safety=barrier,
                             name=f"unfiltered/{ref_name}"))
    notes = ["cbf_qp: sampled-data CBF-QP for dt = " + f"{dt:g} s, hold factor {hold_factor:g}, "
             + ("exact projection onto the tightened input set (one input)" if system.m == 1
                else "sequential QPs solved with Clarabel, re-checked exactly") + "."]
    solves: dict[str, tuple[int, int]] = {}
    if predictive:
        pf = PredictiveFilter(barrier, horizon=10, dt=0.05,
                              fallback=CBFQP(barrier, dt=0.05, hold_factor=hold_factor, qp_backend="clarabel"))
        k = min(predictive_count, count)
        runs.append(simulate(system, pf, refs[0][1], x0[:k], min(predictive_t_final, t_final), dt=pf.dt,
                             name="predictive/push-out"))
        notes.append(f"predictive: MPC, horizon 10, dt 0.05 s, terminal set C, CBF-QP fallback, on the first {k} "
                     "initial states.")
        solves["predictive"] = (int(pf.solves), int(pf.failures))
    rows = [run_row(r, hold_factor, solves) for r in runs]
    qp_rows = [row for row in rows if row["filter"] == "cbf_qp"]
    entry = {
        "trajectories": int(count), "seed": int(seed), "t_final": float(t_final), "references": references,
        "rows": rows, "passed": bool(all(row["left_C"] == 0 for row in qp_rows)) if qp_rows else None,
        "notes": notes, "seconds": time.perf_counter() - started,
    }
    return json_safe(entry), runs


def run_row(run, hold_factor: float | None = None, solves: dict | None = None) -> dict:
    """The certificate's row of one closed-loop run named ``filter/reference`` (schema: closed_loop.rows)."""
    f = run.figures
    filt, ref_name = run.name.split("/", 1)
    row = {
        "filter": filt, "reference": ref_name, "trajectories": f["trajectories"], "dt": f["dt"],
        "t_final": float(run.t[-1]), "left_C": f["left_C"], "left_S": f["left_S"], "left_true_S": f["left_true_S"],
        "min_h_theta": f["min_h_theta"], "min_h": f["min_h"], "mean_deviation": f["mean_deviation"],
        "mean_step_ms": f["mean_step_ms"], "max_step_ms": f["max_step_ms"], "tolerance_C": f["tolerance_C"],
        "tolerance_C_integration": f["tolerance_C_integration"], "tolerance_C_between": f["tolerance_C_between"],
        "integration_error": f["integration_error_sum_max"], "steps_not_feasible": f["steps_not_feasible"],
        # Only a filter with a constraint can be infeasible; for u_des passed through the count means nothing.
        "steps_infeasible_in_C": None if filt == "unfiltered" else f["steps_infeasible_in_C"],
        "min_h_theta_samples": f["min_h_theta_samples"],
        "observe": f["observe"], "modes": f["modes"],
    }
    if filt == "cbf_qp" and hold_factor is not None:
        row["hold_factor"] = float(hold_factor)
    if solves and filt in solves:
        row["solves"], row["fallbacks"] = solves[filt]
    return row


def closed_loop_plot(runs: list, barrier, max_trajectories: int = 8):
    """A callable that draws the study's figure (trajectories over S, C and the kernel; u(t); h_theta(t))."""
    return lambda: plot_closed_loop(runs, barrier.system, barrier, path=None, max_trajectories=max_trajectories)
