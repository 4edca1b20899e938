#!/usr/bin/env bash
# Trains the `small` model on a synthetic dataset, stage by stage, on CPU. Every stage resumes if interrupted.
# usage: scripts/train_small.sh DATA_DIR MODEL_DIR [steps multiplier, default 1]
set -euo pipefail
DATA=${1:?data folder}; MODEL=${2:?model folder}; SCALE=${3:-1}
MC=${MC:-.venv/bin/maskcontrol}
steps() { python3 -c "print(max(1, int($1 * $SCALE)))"; }
run() {  # stage steps batch [extra args]
  local stage=$1 n; n=$(steps "$2"); shift 2
  local resume=""; [ -f "$MODEL/training_state/$stage.pt" ] && resume="--resume"
  echo "== $stage ($n steps) $(date -u +%FT%TZ)"
  /usr/bin/time -f "$stage took %e s" $MC -v train "$stage" --data "$DATA" --model "$MODEL" --preset small \
    --steps "$n" --log-every 50 --save-every 250 $resume "$@"
}
run tokenizer 500 --batch-size 32 --lr 4e-4 --warmup 100 --eval-every 0
run transformer 600 --batch-size 32 --lr 4e-4 --warmup 100 --eval-every 0
run residual 300 --batch-size 32 --lr 4e-4 --warmup 100 --eval-every 0
run control 160 --batch-size 16 --lr 2e-4 --warmup 25 --eval-every 0
run evaluator 300 --batch-size 32 --lr 2e-4 --warmup 25 --eval-every 0
echo "== done $(date -u +%FT%TZ)"
