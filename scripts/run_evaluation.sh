#!/usr/bin/env bash
# The numbers of EVALUATION.md: the bundled model on the embedded synthetic test split, every generated row
# with its paired row before the rig solve (--compare-finish).
# usage: scripts/run_evaluation.sh DATA_DIR OUT_DIR [LIMIT] [REPEATS]   (THREADS=N sets torch's CPU threads)
set -euo pipefail
DATA=${1:?data folder}; OUT=${2:?output folder}; LIMIT=${3:-64}; REPEATS=${4:-2}
MC=${MC:-.venv/bin/maskcontrol}
mkdir -p "$OUT"
ev() {  # name protocol [args]
  local name=$1; shift
  /usr/bin/time -f "$name took %e s" $MC evaluate --data "$DATA" --limit "$LIMIT" --repeats "$REPEATS" \
    --compare-finish --no-progress --out "$OUT/$name.json" --markdown "$OUT/$name.md" \
    ${THREADS:+--threads "$THREADS"} "$@"
}
ev t2m --protocol t2m
ev pelvis --protocol pelvis
ev all --protocol all
ev tab5 --protocol tab5
ev hsi_head_height --protocol hsi_head_height
ev hsi_barrier --protocol hsi_barrier
ev hsi_square --protocol hsi_square
