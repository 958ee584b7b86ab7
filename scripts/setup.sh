#!/usr/bin/env bash
# Create .venv and install pcbf-verify with the pinned versions and the extras test + hj (idempotent).
#
# torch is pinned to 2.13.0 in constraints.txt; the CPU wheel (2.13.0+cpu) sorts above PyPI's
# CUDA build of the same release, so pip takes it when it is reachable (a find-links folder or
# the CPU index). A CUDA build is a multi-GB download: the check at the end refuses one.
# Environment: PYTHON (interpreter for the venv, default python3), PCBF_REINSTALL=1 (force pip).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
  echo "setup: $PY is missing or older than Python 3.10" >&2
  exit 2
fi
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c "import pcbf_verify, certify, learner, pytest, jax, hj_reachability" >/dev/null 2>&1 \
   || [ "${PCBF_REINSTALL:-0}" = 1 ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  # --only-binary torch: never build torch from source, and never pick an sdist by accident.
  .venv/bin/python -m pip install -q -c constraints.txt --only-binary torch -e ".[test,hj]"
fi
# A CUDA torch on a CPU-only machine is gigabytes of dead weight and not the version the tests pin.
.venv/bin/python - <<'PY'
import sys
import torch
if torch.version.cuda is not None:
    sys.exit(f"setup: torch {torch.__version__} is a CUDA build; install the CPU wheel torch==2.13.0+cpu")
if not torch.__version__.startswith("2.13.0"):
    sys.exit(f"setup: torch {torch.__version__} installed, constraints.txt pins 2.13.0")
PY
