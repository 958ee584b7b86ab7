"""``python -m pcbf_verify.groundtruth SYSTEM``: compute (or read from the cache) a kernel and print its summary."""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from pcbf_verify.errors import InputError
from pcbf_verify.groundtruth.analytic import analytic_ground_truth
from pcbf_verify.groundtruth.hj import default_cache_dir, hj_ground_truth
from pcbf_verify.groundtruth.kernel import coverage_and_leak
from pcbf_verify.systems import get_system

PROG = "python -m pcbf_verify.groundtruth"
MAX_COMPARISON_POINTS = 100_000_000  # --samples per axis, to the power n: 100 times the default 1000^2


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are one line (exit code 2) instead of the usage block."""

    def error(self, message: str):
        raise InputError(f"{message} (see --help)")


def main(argv: list[str] | None = None) -> int:
    """``python -m pcbf_verify.groundtruth SYSTEM``: compute (or read from the cache) a kernel and print its summary."""
    try:
        return _main(argv)
    except InputError as exc:
        print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout closed early (``... | head``): nothing more to say, and no traceback
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keeps the interpreter's final flush quiet
        except OSError:
            pass
        return 141


def _main(argv: list[str] | None) -> int:
    parser = _Parser(
        prog=PROG,
        description="Compute the viability kernel of a system (analytic or HJ) and, where an analytic kernel "
        "exists, how far the HJ kernel is from it.  Prints JSON; warms the HJ cache.",
    )
    parser.add_argument("system", help="catalog name or package.module:function")
    parser.add_argument("--source", choices=("analytic", "hj"), default="hj")
    parser.add_argument("--resolution", type=int, nargs="+", default=None, help="nodes per axis (one or n values)")
    parser.add_argument("--cache-dir", default=None, help=f"HJ cache folder (default {default_cache_dir()})")
    parser.add_argument("--no-cache", action="store_true", help="neither read nor write the HJ cache")
    parser.add_argument("--accuracy", default="very_high", choices=("low", "medium", "high", "very_high"))
    parser.add_argument("--samples", type=int, default=1000, help="samples per axis for the comparison")
    parser.add_argument("--disturbance", type=float, nargs="+", default=None, metavar="D",
                        help="HJ only: the robust kernel of x' = f + g u + d, |d_i| <= D_i (one D for all states or "
                        "one per state); the analytic comparison is then with the kernel without a disturbance")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    # The errors below are InputErrors: main prints them as one line.
    system = get_system(args.system)
    if args.samples < 2 or float(args.samples) ** system.n > MAX_COMPARISON_POINTS:
        raise InputError(f"--samples {args.samples} per axis: needs at least 2 and at most {MAX_COMPARISON_POINTS:.0e} "
                         f"points in {system.n} dimensions")
    resolution = None
    if args.resolution:
        resolution = args.resolution[0] if len(args.resolution) == 1 else tuple(args.resolution)
    if args.source == "analytic":
        if args.disturbance:
            raise InputError("--disturbance needs --source hj (the analytic kernels have no disturbance)")
        gt = analytic_ground_truth(system, resolution)
    else:
        gt = hj_ground_truth(
            system,
            resolution if resolution is not None else ((241, 241) if system.n == 2 else (61, 61, 61)),
            cache_dir=args.cache_dir,
            use_cache=not args.no_cache,
            accuracy=args.accuracy,
            disturbance=args.disturbance,
        )
    report = gt.describe()
    report["disturbance"] = gt.info.get("disturbance")
    if system.kernel is not None:
        cov = coverage_and_leak(lambda x: np.where(system.in_kernel(x), 1.0, -1.0), gt, args.samples)
        sym = (cov.area_k - cov.area_intersection) + cov.leak
        report["analytic_kernel_area"] = system.kernel_area
        report["symmetric_difference"] = sym
        report["symmetric_difference_fraction"] = sym / system.kernel_area if system.kernel_area else None
        report["grid_minus_exact"] = cov.area_k - cov.area_intersection
        report["exact_minus_grid"] = cov.leak
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

