"""Time per step of each safety filter, the lecture's closed-loop comparison, and closed-loop invariance of the committed models.

    python benchmarks/bench_filters.py [--out benchmarks/results/filters.md] [--quick] [--trajectories 64]

The invariance section runs the committed reports/*/model.pt (where present) with the
report's references (push-out, bang-bang), dt = 0.02 s, the plain CBF-QP (condition at
the samples only) and the sampled-data CBF-QP (CBFQP(barrier, dt=dt)).

Targets (one state per call, as a controller runs it): < 1 ms for the one-input
closed form, < 5 ms for the Clarabel QP.  Written with the machine it ran on.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pcbf_verify.app.common import ArgumentParser, int_at_least, run_guarded  # noqa: E402
from pcbf_verify.barrier import Alpha, NeuralBarrier  # noqa: E402
from pcbf_verify.filters import (  # noqa: E402
    CBFQP,
    BasicFilter,
    GridValueFilter,
    PredictiveFilter,
    Unfiltered,
    braking_value,
    braking_value_grid,
    lecture_reference,
    lqr_backup,
    sample_in_set,
    simulate,
)
from pcbf_verify.filters.figures import comparison_table, set_area, table_markdown  # noqa: E402
from pcbf_verify.systems import get_system  # noqa: E402


def machine() -> str:
    """Return a one-paragraph description of the machine."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"- platform: {platform.platform()}\n- python: {platform.python_version()}\n"
        f"- os.cpu_count(): {os.cpu_count()}\n- CPU: {cpu}\n- torch threads: {torch.get_num_threads()}\n"
        f"- load average (1, 5, 15 min) at the end: {', '.join(f'{v:.2f}' for v in os.getloadavg())} "
        "(the machine is shared; a load above the core count inflates every number)\n"
    )


def per_step(filt, x: np.ndarray, u: np.ndarray, repeat: int) -> tuple[float, float, float]:
    """Return median, mean and max milliseconds of one-state filter calls."""
    times = []
    for k in range(repeat):
        i = k % len(x)
        t0 = time.perf_counter()
        filt(x[i : i + 1], u[i : i + 1], 0.0)
        times.append(time.perf_counter() - t0)
    t = 1e3 * np.array(times)
    return float(np.median(t)), float(t.mean()), float(t.max())


MAX_TRAJECTORIES = 10_000  # 4 x 250 filter steps each, one after another: more is days of simulation


def main() -> None:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "filters.md"))
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    parser.add_argument("--trajectories", type=int_at_least(1, MAX_TRAJECTORIES), default=64,
                        help="initial states per committed model in the invariance section (default 64, at most "
                        f"{MAX_TRAJECTORIES}: each is simulated 4 times, one after another)")
    args = parser.parse_args()
    repeat = 60 if args.quick else 400
    # One state per call: torch's intra-op threads only add synchronization (on a busy
    # 2-core machine a 32x32 matmul took 30 ms with 2 threads, 0.05 ms with 1).
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)

    pend = get_system("pendulum_lqr")
    qb = lqr_backup(pend)
    quad = qb.barrier(gamma=1.0)
    torch.manual_seed(0)
    neural = NeuralBarrier(pend, hidden=(32, 32), alpha=Alpha(gamma=1.0))  # untrained: timing only
    dint = get_system("double_integrator")
    axes, V = braking_value_grid(dint, 241)
    hj = GridValueFilter(dint, axes, V)
    hj.eps = hj.switch_level(0.02)

    xs = sample_in_set(pend, quad.h, 64, rng)
    us = rng.uniform(-3, 3, (64, 1))
    xd = sample_in_set(dint, braking_value, 64, rng)
    ud = rng.uniform(-1, 1, (64, 1))
    rows = []
    cases = [
        ("CBF-QP closed form", "quadratic (analytic)", CBFQP(quad, method="closed_form"), xs, us, 1.0),
        ("CBF-QP closed form", "neural 2x32 tanh", CBFQP(neural, method="closed_form"), xs, us, 1.0),
        ("CBF-QP Clarabel via cvxpy (DPP)", "quadratic (analytic)", CBFQP(quad, method="qp", qp_backend="cvxpy"), xs, us, 5.0),
        ("CBF-QP Clarabel via cvxpy (DPP)", "neural 2x32 tanh", CBFQP(neural, method="qp", qp_backend="cvxpy"), xs, us, 5.0),
        ("CBF-QP Clarabel direct", "quadratic (analytic)", CBFQP(quad, method="qp", qp_backend="clarabel"),
         xs, us, 5.0),
        ("CBF-QP Clarabel direct", "neural 2x32 tanh", CBFQP(neural, method="qp", qp_backend="clarabel"),
         xs, us, 5.0),
        ("CBF-QP sampled-data closed form (dt 0.02)", "quadratic (analytic)",
         CBFQP(quad, method="closed_form", dt=0.02), xs, us, 1.0),
        ("CBF-QP sampled-data closed form (dt 0.02)", "neural 2x32 tanh",
         CBFQP(neural, method="closed_form", dt=0.02), xs, us, 1.0),
        ("CBF-QP sampled-data sequential QPs (dt 0.02)", "neural 2x32 tanh",
         CBFQP(neural, method="qp", dt=0.02), xs, us, 5.0),
        ("basic (LQR backup)", "LQR ellipse", BasicFilter(pend, qb, qb.backup, qb.switch_threshold(0.01)),
         xs, us, None),
        ("HJ least-restrictive", "braking value, 241^2 grid (double integrator)", hj, xd, ud, None),
    ]
    for name, barrier, filt, x, u, target in cases:
        med, mean, mx = per_step(filt, x, u, repeat)
        rows.append({"filter": name, "barrier": barrier, "median_ms": med, "mean_ms": mean, "max_ms": mx,
                     "target_ms": target, "meets": None if target is None else med < target})
    pf = PredictiveFilter(quad, horizon=10, dt=0.05)
    x0 = sample_in_set(pend, quad.h, 2, rng)
    r = simulate(pend, pf, lecture_reference(pend), x0, 2.0 if args.quick else 6.0, dt=0.05)
    st = 1e3 * r.step_time.ravel()
    rows.append({"filter": "predictive (IPOPT, N=10, warm start)", "barrier": "quadratic (analytic)",
                 "median_ms": float(np.median(st)), "mean_ms": float(st.mean()), "max_ms": float(st.max()),
                 "target_ms": None, "meets": None})

    # The lecture's comparison on pendulum_lqr: lecture u_des from random states of C.
    T = 4.0 if args.quick else 8.0
    x0 = sample_in_set(pend, quad.h, 4 if args.quick else 10, rng)
    runs = [
        simulate(pend, CBFQP(quad), lecture_reference(pend), x0, T, dt=0.01, name="cbf_qp"),
        simulate(pend, CBFQP(quad, dt=0.01), lecture_reference(pend), x0, T, dt=0.01, name="cbf_qp sampled-data"),
        simulate(pend, BasicFilter(pend, qb, qb.backup, qb.switch_threshold(0.01)), lecture_reference(pend), x0, T,
                 dt=0.01, safety=quad, name="basic"),
        simulate(pend, PredictiveFilter(quad, horizon=10, dt=0.05), lecture_reference(pend), x0, T, dt=0.05,
                 name="predictive"),
        simulate(pend, Unfiltered(pend), lecture_reference(pend), x0, T, dt=0.01, safety=quad, name="unfiltered"),
    ]
    area_C = set_area(quad.h, pend)
    # The predictive filter's safe set is implicit: the states of S from which the MPC is feasible.
    pts = 11 if args.quick else 25
    lo, hi = pend.safe_set_bounds()
    g = np.stack([a.ravel() for a in np.meshgrid(*[np.linspace(lo[i], hi[i], pts) for i in range(2)])], axis=1)
    mpc = PredictiveFilter(quad, horizon=10, dt=0.05)
    ok = []
    for xi in g:
        mpc.reset()
        ok.append(mpc.plan(xi, np.zeros(1))[0] is not None)
    area_mpc = float(np.mean(ok) * np.prod(hi - lo))
    sizes = {"cbf_qp": area_C, "cbf_qp sampled-data": area_C, "basic": area_C, "unfiltered": None,
             "predictive": area_mpc}
    table = comparison_table(runs, sizes)
    hj_area = set_area(lambda z: hj.value(z), dint, level=hj.eps)

    invariance = invariance_rows(8 if args.quick else args.trajectories)

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = [
        "# Safety filters: time per step and closed-loop comparison\n",
        f"Command: `python benchmarks/bench_filters.py{' --quick' if args.quick else ''}` "
        f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})\n",
        "## Machine\n", machine(),
        f"\n## Time per step (one state per call, {repeat} calls; predictive: closed loop, warm-started)\n",
        table_markdown(rows),
        "\n## Lecture comparison on pendulum_lqr (u_des: +3, -3, +3 for 2 s each, then the stabilizing law)\n",
        f"Safe set size = area of the filter's invariant set in (theta, theta_dot): the LQR ellipse "
        f"C = {{rho - x'Px >= 0}} for CBF-QP and basic ({area_C:.4g}; S has area "
        f"{float(np.prod(np.subtract(*pend.safe_set_bounds()[::-1]))):.4g}, the viability kernel "
        f"{pend.kernel_area:.4g}). The predictive filter's set is implicit: the states of S's box from which "
        f"the MPC (N = 10, dt = 0.05 s, cold start) is feasible, on a {pts}x{pts} grid ({area_mpc:.4g}). "
        "left_C / left_S: fraction of trajectories leaving beyond the "
        "integration + between-observed-points tolerance (see docs/filters.md).\n",
        table_markdown(table),
        f"\nHJ filter on the double integrator: {{V >= eps}} has area {hj_area:.4g} "
        f"(eps = {hj.eps:.3g}; the kernel has {dint.kernel_area:.4g}).\n",
        f"\n## Closed-loop invariance of the committed models ({8 if args.quick else args.trajectories} "
        "initial states uniform in C, seed 0, dt = 0.02 s, 5 s, 3 observed points inside each hold)\n",
        "plain = CBF-QP with the condition at the samples only; sampled = `CBFQP(barrier, dt=0.02)` "
        "(hold factor 2). left_C counts trajectories with an observed h_theta below -tol; inf_in_C = steps at a "
        "state of C where no input met the (tightened) constraint, infeasible = all such steps (in C or not); "
        "outside = the other steps at states outside C.\n",
        table_markdown(invariance) if invariance else "(no committed models found)\n",
    ]
    out.write_text("\n".join(text))
    print(out.read_text())


def invariance_rows(count: int) -> list[dict]:
    """Return one row per committed model, reference and CBF-QP variant: exits of C and infeasible steps."""
    from pcbf_verify.checkpoint import load_model
    from pcbf_verify.filters import BangBang
    from pcbf_verify.filters.study import push_out_reference

    rows = []
    for name in ("inverted_pendulum", "double_integrator"):
        path = ROOT / "reports" / name / "model.pt"
        if not path.is_file():
            continue
        barrier = load_model(path).barrier
        system = barrier.system
        x0 = sample_in_set(system, barrier.h, count, np.random.default_rng(0))
        for ref_name, ref in (("push-out", push_out_reference(system)), ("bang-bang", BangBang(system))):
            for variant, filt in (("plain", CBFQP(barrier)), ("sampled", CBFQP(barrier, dt=0.02))):
                f = simulate(system, filt, ref, x0, 5.0, dt=0.02).figures
                rows.append({"model": name, "u_des": ref_name, "cbf_qp": variant, "left_C": f["left_C"],
                             "min_h_theta": f["min_h_theta"], "tol": f["tolerance_C"],
                             "inf_in_C": f["steps_infeasible_in_C"], "infeasible": f["modes"].get("infeasible", 0),
                             "outside": f["modes"].get("outside", 0),
                             "mean_step_ms": f["mean_step_ms"]})
    return rows


if __name__ == "__main__":
    raise SystemExit(run_guarded("bench_filters", lambda: main() or 0))
