"""The Dask flags of pcbf-certify and pcbf-train: ``--workers N`` (a local cluster) or ``--scheduler ADDRESS``.

Without either flag everything runs in-process and Dask is not imported.  The spec is checked
before any long work: ``--workers 0``, both flags at once or a malformed address are one line and
exit 2; an unreachable scheduler is one line and exit 2 after certify.cluster.CONNECT_SECONDS.
"""

from __future__ import annotations

import argparse
import os

from certify.cluster import CONNECT_SECONDS, ClusterSpec
from pcbf_verify.app.common import int_at_least

# A local cluster is processes on this machine: far more of them than cores only waits (and each takes memory);
# 100000 of them would take the machine down before the first task.
MAX_LOCAL_WORKERS = max(8, 4 * (os.cpu_count() or 1))


def add_cluster_arguments(p: argparse.ArgumentParser, what: str) -> None:
    """Add --workers and --scheduler to a parser; ``what`` names the work that runs on the cluster."""
    group = p.add_mutually_exclusive_group()
    group.add_argument("--workers", metavar="N", type=int_at_least(1, MAX_LOCAL_WORKERS), default=None,
                       help=f"run {what} as Dask tasks on a local cluster of N worker processes, at most "
                       f"{MAX_LOCAL_WORKERS} here (4 per core; needs the dask extra; default: everything in-process, "
                       "Dask not imported). The verdict and every count do not depend on N")
    group.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help=f"run {what} on an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (started with "
                       "`dask scheduler`, workers with `dask worker ADDRESS` in this environment; Slurm/PBS: "
                       f"docs/distributed.md); unreachable within {CONNECT_SECONDS:g} s is an input error (exit 2)")


def cluster_spec(args: argparse.Namespace) -> ClusterSpec | None:
    """The ClusterSpec the flags ask for (None: in-process), checked (InputError with one line)."""
    if args.workers is None and args.scheduler is None:
        return None
    spec = ClusterSpec(workers=args.workers, scheduler=args.scheduler)
    spec.validate()
    return spec

