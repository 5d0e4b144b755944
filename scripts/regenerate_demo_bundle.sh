#!/usr/bin/env bash
# Regenerate bundles/artemis-demo from scratch: data -> cache -> train -> evaluate -> export.
# Every knob is an environment variable; the defaults are the shipped demo bundle's recipe:
# the paper-tables splits (train 240 logs seed 101 and train-large 480 logs seed 104, trained
# on together; val 10 logs seed 102; held-out test 30 logs seed 103; the three front cameras)
# and 600 + 7200 steps at batch 16, validated on val (never on test). About 2 h 15 min on an
# otherwise idle 2-core machine: ~36 min data, ~10 min cache, ~70 min training, ~15 min
# evaluation and export.
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=${BIN:-.venv/bin}
WORK=${WORK:-runs/demo-bundle}
DATA=${DATA:-$WORK/data}
CACHE=${CACHE:-$WORK/cache}
RUN=${RUN:-$WORK/train}
EVAL=${EVAL:-$WORK/eval}
BUNDLE=${BUNDLE:-bundles/artemis-demo}
# Training splits as "NAME:LOGS:SEED ...": the model trains on their union.
TRAIN_SPLITS=${TRAIN_SPLITS:-train:240:101 train-large:480:104}
VAL_SCENES=${VAL_SCENES:-10}
TEST_SCENES=${TEST_SCENES:-30}
VAL_SEED=${VAL_SEED:-102}
TEST_SEED=${TEST_SEED:-103}
CAMERAS=${CAMERAS:-CAM_F0,CAM_L0,CAM_R0}
WORKERS=${WORKERS:-2}
STEPS_PERCEPTION=${STEPS_PERCEPTION:-600}
STEPS_E2E=${STEPS_E2E:-7200}
BATCH_SIZE=${BATCH_SIZE:-16}
SEED=${SEED:-0}
# Probability per training sample of zeroing the ego acceleration in its status.
ACCELERATION_DROPOUT=${ACCELERATION_DROPOUT:-0}

step() { printf '\n== %s\n' "$*"; }

TRAIN_NAMES=() TRAIN_DESCRIPTION=() SPLIT_SPECS=()
for spec in $TRAIN_SPLITS; do
  IFS=: read -r name logs seed <<<"$spec"
  TRAIN_NAMES+=("$name") TRAIN_DESCRIPTION+=("$name seed $seed ($logs logs)")
  SPLIT_SPECS+=("$name $logs $seed")
done
SPLIT_SPECS+=("val $VAL_SCENES $VAL_SEED" "test $TEST_SCENES $TEST_SEED")
TRAIN_SPLIT=$(IFS=,; echo "${TRAIN_NAMES[*]}")
TRAINED_ON=$(IFS=,; echo "${TRAIN_DESCRIPTION[*]}" | sed 's/,/, /g')

step "1/5 synthetic data (train: $TRAINED_ON; $VAL_SCENES val, $TEST_SCENES test logs) -> $DATA"
for spec in "${SPLIT_SPECS[@]}"; do
  set -- $spec
  [ -d "$DATA/navsim_logs/$1" ] || "$BIN/artemis" world generate --out "$DATA" --split "$1" \
    --scenes "$2" --seed "$3" --cameras "$CAMERAS" --workers "$WORKERS"
done

step "2/5 feature cache (navtrain filter: 4 + 10 frames, a window at every frame) -> $CACHE"
for split in "${TRAIN_NAMES[@]}" val test; do
  "$BIN/artemis" cache --data "$DATA" --split "$split" --config demo --out "$CACHE" --workers "$WORKERS" --no-progress
done

step "3/5 staged training -> $RUN"
"$BIN/artemis" train --data "$DATA" --split "$TRAIN_SPLIT" --val-split val --config demo --out "$RUN" \
  --cache "$CACHE" --steps-perception "$STEPS_PERCEPTION" --steps-e2e "$STEPS_E2E" \
  --batch-size "$BATCH_SIZE" --seed "$SEED" --acceleration-dropout "$ACCELERATION_DROPOUT" \
  --val-every 1000 --checkpoint-every 100 --no-progress \
  $( [ -f "$RUN/checkpoints/last.pt" ] && echo --resume )
"$BIN/artemis" train plot "$RUN"

step "4/5 evaluate on the held-out test split (PDMS / EPDMS, open-loop ADE/FDE)"
METRIC_CACHE=${METRIC_CACHE:-$WORK/metric-cache}
"$BIN/artemis" eval --checkpoint "$RUN/checkpoints/end_to_end.pt" --data "$DATA" --split test --out "$EVAL/artemis" \
  --cache "$METRIC_CACHE" --workers "$WORKERS" --no-progress --by scenario
for planner in constant-velocity human pdm-closed ego-mlp; do
  "$BIN/artemis" eval --planner "$planner" --data "$DATA" --split test --train-split "${TRAIN_NAMES[0]}" --out "$EVAL/$planner" \
    --cache "$METRIC_CACHE" --workers "$WORKERS" --no-progress
done
"$BIN/python" scripts/demo_bundle_scores.py --run "$RUN" --cache "$CACHE" --split test \
  --eval artemis="$EVAL/artemis" --eval constant_velocity="$EVAL/constant-velocity" \
  --eval human="$EVAL/human" --eval pdm_closed="$EVAL/pdm-closed" --eval ego_mlp="$EVAL/ego-mlp" \
  --out "$WORK/scores.json"

step "5/5 export -> $BUNDLE (the figures above go into its manifest)"
"$BIN/artemis" export --checkpoint "$RUN/checkpoints/end_to_end.pt" --out "$BUNDLE" --execution perception=cpu/fp32 \
  --name artemis-demo --data "synthetic: trained on $TRAINED_ON, val seed $VAL_SEED ($VAL_SCENES logs), scores on the held-out test split seed $TEST_SEED ($TEST_SCENES logs); $STEPS_PERCEPTION + $STEPS_E2E steps at batch $BATCH_SIZE, seed $SEED, acceleration dropout $ACCELERATION_DROPOUT" \
  --scores "$WORK/scores.json" --force
"$BIN/artemis" eval --bundle "$BUNDLE" --data "$DATA" --split test --out "$EVAL/bundle" \
  --cache "$METRIC_CACHE" --workers "$WORKERS" --no-progress
