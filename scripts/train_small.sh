#!/usr/bin/env bash
# The training campaign of the `small` model on CPU: the single source of every stage's flags.
# usage: scripts/train_small.sh DATA_DIR MODEL_DIR [steps multiplier, default 1] [INIT_MODEL_DIR]
#   DATA_DIR is re-created from its seed when it is missing (DATA_N clips, DATA_SEED; default 20000 / 11).
#   INIT_MODEL_DIR (e.g. src/maskcontrol/pretrained/default): start each stage from that model's component
#   (fine-tuning) instead of random weights; its normaliser is kept so the weights stay valid, and the
#   components the run does not train are copied from it.
#   STAGES="transformer control" limits the stages (default: all six, in order). The decoder stage fine-tunes
#   the tokenizer's decoder in place on the folder's own generated tokens (after the transformers it samples).
#   TRANSFORMER_LR / TRANSFORMER_WARMUP (default 4e-4 / 100) set the masked transformer's; round 6 fine-tuned
#   round 5's at 2e-4 / 50 (STAGES=transformer, multiplier 2.5: 1,500 steps).
#   Every stage checkpoints atomically every 250 steps and resumes from its last checkpoint when run again, so
#   the campaign survives being killed: run the same command again.
set -euo pipefail
DATA=${1:?data folder}; MODEL=${2:?model folder}; SCALE=${3:-1}; INIT=${4:-}
MC=${MC:-.venv/bin/maskcontrol}
STAGES=${STAGES:-tokenizer transformer residual decoder control evaluator}
DATA_N=${DATA_N:-20000}; DATA_SEED=${DATA_SEED:-11}
steps() { python3 -c "print(max(1, int($1 * $SCALE)))"; }
if [ ! -f "$DATA/train.txt" ]; then
  echo "== synthesizing $DATA ($DATA_N clips, seed $DATA_SEED) $(date -u +%FT%TZ)"
  $MC data synth --out "$DATA" --n "$DATA_N" --seed "$DATA_SEED"
fi
mkdir -p "$MODEL"
if [ -n "$INIT" ] && [ ! -f "$MODEL/normalizer.npy" ]; then cp "$INIT/normalizer.npy" "$INIT/pipeline.json" "$MODEL/"; fi
# The components this run does not train come from INIT (a stage reads the ones trained before it).
for component in tokenizer transformer residual control evaluator; do
  case " $STAGES " in *" $component "*) continue ;; esac
  if [ -n "$INIT" ] && [ -d "$INIT/$component" ] && [ ! -d "$MODEL/$component" ]; then
    cp -r "$INIT/$component" "$MODEL/$component"
  fi
done
run() {  # stage steps batch [extra args]
  local stage=$1 n; n=$(steps "$2"); shift 2
  case " $STAGES " in *" $stage "*) ;; *) return 0 ;; esac
  local start=""
  if [ -f "$MODEL/training_state/$stage.pt" ]; then start="--resume"
  elif [ -n "$INIT" ] && [ -d "$INIT/$stage" ]; then start="--init-from $INIT/$stage"; fi
  echo "== $stage ($n steps) $start $(date -u +%FT%TZ)"
  # shellcheck disable=SC2086
  /usr/bin/time -f "$stage took %e s" $MC -v train "$stage" --data "$DATA" --model "$MODEL" --preset small \
    --steps "$n" --log-every 50 --save-every 250 $start "$@"
}
run tokenizer 500 --batch-size 32 --lr 4e-4 --warmup 100 --eval-every 0
run transformer 600 --batch-size 32 --lr "${TRANSFORMER_LR:-4e-4}" --warmup "${TRANSFORMER_WARMUP:-100}" --eval-every 1000
run residual 400 --batch-size 32 --lr 4e-4 --warmup 100 --eval-every 1000 --layers 2
run decoder 60 --batch-size 16 --lr 1e-4 --warmup 50 --eval-every 200
run control 300 --batch-size 16 --lr 2e-4 --warmup 25 --eval-every 1000
run evaluator 300 --batch-size 32 --lr 2e-4 --warmup 100 --eval-every 500
echo "== done $(date -u +%FT%TZ)"
