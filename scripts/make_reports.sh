#!/usr/bin/env bash
# Regenerate the committed example reports: reports/double_integrator/, reports/inverted_pendulum/ and
# reports/quadrotor/ (12 states: the statistical check, 10^7 samples of C and 1000 IPOPT starts; about 25 minutes).
#
# Per system: the learn-verify loop (pcbf-train --rounds), pcbf-certify into a fresh folder,
# pdflatex on appendix_standalone.tex -> appendix.pdf, and the folder (with model.pt) copied
# over reports/<system>/. A run that ends without a certificate is still reported: the
# report says refuted or inconclusive, and the script goes on with the next system.
# Environment:
#   PCBF_REPORTS_DIR   where the reports go (default reports/; a smoke test points it into /tmp)
#   PCBF_SYSTEMS       systems to run (default "double_integrator inverted_pendulum quadrotor")
#   PCBF_ROUNDS        learn-verify rounds (default 10)
#   PCBF_TRAIN_ARGS    extra pcbf-train flags, e.g. "--iterations 50" for a smoke test
#   PCBF_CERTIFY_ARGS  extra pcbf-certify flags (after the system's own: above 6 states
#                      "--accept statistical --samples 10000000 --starts 1000", the sound proof's limit)
#   PCBF_RECERTIFY     if set: no training; certify the model already in $PCBF_REPORTS_DIR/<system>/model.pt
#                      (after a change to the certifier, the committed reports are rewritten for the same models)
# Exit code: 0 when every report was written (whatever its verdict), else the first failure's.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
DEST=${PCBF_REPORTS_DIR:-reports}
WORK=$(mktemp -d "${TMPDIR:-/tmp}/pcbf-reports.XXXXXX")
trap 'rm -rf "$WORK"' EXIT
status=0
mkdir -p "$DEST"
for system in ${PCBF_SYSTEMS:-double_integrator inverted_pendulum quadrotor}; do
  echo "== $system"
  model="$WORK/$system/model.pt"
  out="$WORK/$system/report"
  mkdir -p "$WORK/$system"
  train=0
  if [ -n "${PCBF_RECERTIFY:-}" ]; then
    cp "$DEST/$system/model.pt" "$model"
  else
    # shellcheck disable=SC2086  # the ARGS variables are lists of flags
    .venv/bin/pcbf-train "$system" --rounds "${PCBF_ROUNDS:-10}" ${PCBF_TRAIN_ARGS:-} -o "$model" --quiet || train=$?
  fi
  if [ "$train" -gt 1 ] || [ ! -f "$model" ]; then
    echo "make_reports: pcbf-train $system failed (exit $train)" >&2
    [ "$status" -ne 0 ] || status=${train:-4}
    continue
  fi
  cert=0
  own=""
  states=$(.venv/bin/python -c 'import sys; from pcbf_verify.systems import get_system; print(get_system(sys.argv[1]).n)' "$system")
  if [ "$states" -gt 6 ]; then own="--accept statistical --samples 10000000 --starts 1000"; fi
  # shellcheck disable=SC2086
  .venv/bin/pcbf-certify "$model" --out "$out" $own ${PCBF_CERTIFY_ARGS:-} || cert=$?
  if [ ! -f "$out/certificate.json" ]; then
    echo "make_reports: pcbf-certify $system wrote no report (exit $cert)" >&2
    [ "$status" -ne 0 ] || status=$cert
    continue
  fi
  if command -v pdflatex >/dev/null 2>&1; then
    # Twice, so figure references resolve; the log stays in the work folder unless it failed.
    if ! (cd "$out" && pdflatex -interaction=nonstopmode -halt-on-error appendix_standalone.tex >pdflatex.log 2>&1 \
          && pdflatex -interaction=nonstopmode -halt-on-error appendix_standalone.tex >>pdflatex.log 2>&1); then
      echo "make_reports: pdflatex failed for $system; see the log tail:" >&2
      tail -20 "$out/pdflatex.log" >&2
      [ "$status" -ne 0 ] || status=5
      continue
    fi
    mv "$out/appendix_standalone.pdf" "$out/appendix.pdf"
    rm -f "$out"/appendix_standalone.{aux,log,out} "$out/pdflatex.log"
  else
    echo "make_reports: pdflatex not found; appendix.pdf not built (apt-get install texlive-latex-base texlive-latex-recommended lmodern)" >&2
  fi
  cp "$model" "$out/model.pt"
  chmod -R u=rwX,go=rX "$out"  # the work folder is private (mktemp); the committed report is for everyone
  rm -rf "$DEST/$system.new"
  cp -r "$out" "$DEST/$system.new"
  rm -rf "$DEST/$system"
  mv "$DEST/$system.new" "$DEST/$system"
  verdict=$(.venv/bin/python -c 'import json,sys; c=json.load(open(sys.argv[1])); print(c["verdict"], c["level"] or "")' "$DEST/$system/certificate.json")
  echo "make_reports: $system: $verdict (pcbf-train exit $train, pcbf-certify exit $cert) -> $DEST/$system"
done
exit "$status"
