#!/usr/bin/env bash
# The numbers of EVALUATION.md: the bundled model on the embedded synthetic test split.
# usage: scripts/run_evaluation.sh DATA_DIR OUT_DIR [LIMIT]   (THREADS=N sets torch's CPU threads)
set -euo pipefail
DATA=${1:?data folder}; OUT=${2:?output folder}; LIMIT=${3:-64}
MC=${MC:-.venv/bin/maskcontrol}
mkdir -p "$OUT"
ev() {  # name protocol [args]
  local name=$1; shift
  /usr/bin/time -f "$name took %e s" $MC evaluate --data "$DATA" --limit "$LIMIT" --no-progress \
    --out "$OUT/$name.json" --markdown "$OUT/$name.md" ${THREADS:+--threads "$THREADS"} "$@"
}
ev t2m --protocol t2m --repeats 2
ev pelvis --protocol pelvis --repeats 1
ev all --protocol all --repeats 1
ev tab5 --protocol tab5 --repeats 1
ev hsi_head_height --protocol hsi_head_height --limit 32
ev hsi_barrier --protocol hsi_barrier --limit 32
ev hsi_square --protocol hsi_square --limit 32
