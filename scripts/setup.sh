#!/usr/bin/env bash
# Create .venv and install pcbf-verify with the pinned versions (idempotent).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c "import pcbf_verify, certify, learner, pytest" >/dev/null 2>&1 || [ "${PCBF_REINSTALL:-0}" = 1 ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -c constraints.txt -e ".[test]"
fi
