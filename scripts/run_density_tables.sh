#!/usr/bin/env bash
# Per-density control tables of the MaskControl core issue: pelvis-only and random-joint control at 1, 2, 5, 25 %
# and all frames, on the test split. usage: scripts/run_density_tables.sh DATA_DIR OUT_DIR [LIMIT]
set -euo pipefail
DATA=${1:?data folder}; OUT=${2:?output folder}; LIMIT=${3:-32}
MC=${MC:-.venv/bin/maskcontrol}
mkdir -p "$OUT"
for protocol in pelvis random; do
  for density in 1 2 5 25% all; do
    name="${protocol}_${density%\%}"
    /usr/bin/time -f "$name took %e s" $MC evaluate --protocol "$protocol" --density "$density" --data "$DATA" \
      --limit "$LIMIT" --repeats 1 --no-progress --out "$OUT/$name.json" --markdown "$OUT/$name.md" \
      ${THREADS:+--threads "$THREADS"}
  done
done
