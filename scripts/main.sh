#!/usr/bin/env bash
# The main job: set up, run the learn-verify loop on the double integrator, then write its certificate report.
#
# pcbf-train exits 1 when the loop ends without a certificate (the model file is still written);
# that is a result, not a failure of this script, so the report is written either way and
# pcbf-certify's exit code (0 certified, 1 refuted, 3 inconclusive) is the script's.
# Environment: PCBF_SYSTEM (default double_integrator), PCBF_ROUNDS (default 10),
# PCBF_TRAIN_ARGS (extra pcbf-train flags), PCBF_RUNS (output folder, default runs/).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
SYSTEM=${PCBF_SYSTEM:-double_integrator}
RUNS=${PCBF_RUNS:-runs}
MODEL="$RUNS/$SYSTEM/model.pt"
REPORT="$RUNS/$SYSTEM/report"
mkdir -p "$RUNS/$SYSTEM"
# shellcheck disable=SC2086  # PCBF_TRAIN_ARGS is a list of flags
train=0
.venv/bin/pcbf-train "$SYSTEM" --rounds "${PCBF_ROUNDS:-10}" ${PCBF_TRAIN_ARGS:-} -o "$MODEL" || train=$?
case "$train" in
  0) echo "main.sh: pcbf-train: the loop ended with a certified model" ;;
  1) echo "main.sh: pcbf-train: the loop ended without a certificate (exit 1); certifying the last model anyway" ;;
  *) echo "main.sh: pcbf-train failed with exit code $train" >&2; exit "$train" ;;
esac
if [ ! -f "$MODEL" ]; then
  echo "main.sh: pcbf-train wrote no model file at $MODEL" >&2
  exit 4
fi
cert=0
.venv/bin/pcbf-certify "$MODEL" --out "$REPORT" || cert=$?
if [ -f "$REPORT/certificate.json" ]; then
  echo "main.sh: report in $REPORT (certificate.json, appendix.md, appendix.tex, junit.xml, figures/)"
else
  echo "main.sh: pcbf-certify wrote no report (exit $cert)" >&2
fi
exit "$cert"
