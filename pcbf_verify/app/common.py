"""What both commands share: exit codes, the guard that turns errors into one line, argument types, kernel flags."""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import traceback
from pathlib import Path
from typing import Callable

from pcbf_verify.checkpoint import nearest_writable_folder
from pcbf_verify.errors import InputError
from pcbf_verify.groundtruth import kernel_choice
from pcbf_verify.terminal import show_progress

EXIT_CERTIFIED, EXIT_REFUTED, EXIT_INPUT, EXIT_INCONCLUSIVE, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130
EXIT_VACUOUS = 5  # the claim holds but C is empty or below --min-volume (as pytest's "no tests collected")


def one_line(message: str) -> str:
    return " ".join(str(message).split()) or "unknown error"


def run_guarded(prog_name: str, fn: Callable[[], int]) -> int:
    """Return ``fn()``; an InputError becomes one line on stderr and 2, Ctrl-C 130, a bug 4 with its traceback."""
    try:
        return int(fn())
    except InputError as exc:
        print(f"{prog_name}: error: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"{prog_name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # stdout closed early (``pcbf-certify --json m.pt | head``): nothing more to say, and no traceback.
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keeps the interpreter's final flush quiet
        except OSError:
            pass
        return 141  # 128 + SIGPIPE, as a shell reports it
    except Exception as exc:
        # Python's own exit status for an uncaught exception is 1, which a CI gate would read as "refuted".
        # A bug gets its own code and keeps its traceback, so it can be reported.
        traceback.print_exc(file=sys.stderr)
        print(f"{prog_name}: internal error: {one_line(f'{type(exc).__name__}: {exc}')[:300]} "
              "(a bug in pcbf-verify, not a verdict; please report it with the traceback above)", file=sys.stderr)
        return EXIT_INTERNAL


class ArgumentParser(argparse.ArgumentParser):
    """argparse that raises InputError instead of printing usage and exiting (so errors stay one line)."""

    def error(self, message: str):
        raise InputError(f"{message} (see --help)")


def int_at_least(low: int, high: int | None = None):
    """Return an argparse type: an integer >= low (and <= high: a budget past it only exhausts memory or time)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be at most {high}, got {text if len(text) <= 30 else text[:30] + '...'}")
        return value

    return parse


def check_output_file(path: Path) -> Path:
    """Return ``path`` if a file can be written there (before the long run), else raise InputError with one line.

    The file is written through a temporary name and renamed, and missing folders are created: so the
    nearest existing folder above it must be a folder we may write in.
    """
    path = Path(path)
    if path.exists() and not path.is_file():
        raise InputError(f"{path}: exists and is not a regular file")
    parent = path.absolute().parent
    if nearest_writable_folder(path, str(path)) == parent:  # the folder is there: try it (a read-only mount, /proc, or root on a foreign file system)
        try:
            fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=parent)
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def float_in(low: float, strict: bool = False):
    """Return an argparse type: a finite number >= low (> low when strict); -0 is read as 0."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(value) or value < low or (strict and value == low):
            bound = f"> {low}" if strict else f">= {low}"
            raise argparse.ArgumentTypeError(f"must be a finite number {bound}, got {text}")
        # -0 passes "value >= 0"; normalized, so no "-0" reaches the claim text or the certificate.
        return 0.0 if value == 0 else value

    return parse


def add_kernel_arguments(p: argparse.ArgumentParser) -> None:
    """Add --kernel, --kernel-grid and --kernel-cache (pcbf-certify and pcbf-train --rounds)."""
    p.add_argument("--kernel", choices=["analytic", "hj", "none"], default=None,
                   help="viability kernel K for coverage vol(C ∩ K)/vol(K) and leak vol(C \\ K): 'analytic' (the "
                   "system's closed form; the default where it has one), 'hj' (Hamilton-Jacobi reachability, 2-D or "
                   "3-D with a box U, optional extra 'hj'; cached by system fingerprint), 'none' (default otherwise)")
    p.add_argument("--kernel-grid", metavar="N", type=int_at_least(8), default=None,
                   help="nodes per axis of the HJ grid (default 121 in 2-D, 41 in 3-D)")
    p.add_argument("--kernel-cache", metavar="DIR", default=None,
                   help="folder of the HJ cache (default $PCBF_VERIFY_CACHE/hj, else "
                   "$XDG_CACHE_HOME/pcbf-verify/hj, else ~/.cache/pcbf-verify/hj)")


def kernel_from_args(args: argparse.Namespace, system, prog: str, quiet: bool = False):
    """Return the KernelChoice the kernel flags ask for (HJ: from the cache, or solved now with a line saying so)."""
    if args.kernel != "hj" and (args.kernel_grid is not None or args.kernel_cache is not None):
        raise InputError("--kernel-grid and --kernel-cache only apply with --kernel hj")
    if args.kernel_cache is not None and not args.kernel_cache.strip():
        raise InputError("--kernel-cache is an empty path")  # an unset shell variable, not the current folder

    def say(line: str) -> None:
        if not quiet:
            print(f"{prog}: {line}", file=sys.stderr, flush=True)

    return kernel_choice(system, args.kernel, resolution=args.kernel_grid, cache_dir=args.kernel_cache, say=say,
                         progress=show_progress(quiet))
