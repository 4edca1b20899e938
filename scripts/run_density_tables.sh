#!/usr/bin/env bash
# Per-density control tables: pelvis-only, random-joint and all-six-joints control at 1, 2, 5, 25 % and all
# frames, on the test split, each with the paired row of the same motions before the rig solve.
# usage: scripts/run_density_tables.sh DATA_DIR OUT_DIR [LIMIT] [REPEATS]   (THREADS=N: torch's CPU threads)
set -euo pipefail
DATA=${1:?data folder}; OUT=${2:?output folder}; LIMIT=${3:-32}; REPEATS=${4:-2}
MC=${MC:-.venv/bin/maskcontrol}
mkdir -p "$OUT"
for protocol in pelvis random all; do
  for density in 1 2 5 25% all; do
    name="${protocol}_${density%\%}"
    /usr/bin/time -f "$name took %e s" $MC evaluate --protocol "$protocol" --density "$density" --data "$DATA" \
      --limit "$LIMIT" --repeats "$REPEATS" --compare-finish --no-progress --out "$OUT/$name.json" \
      --markdown "$OUT/$name.md" ${THREADS:+--threads "$THREADS"}
  done
done
