#!/usr/bin/env bash
# Regenerate bundles/artemis-demo from scratch: data -> cache -> train -> export -> evaluate.
# Every knob is an environment variable (defaults: the shipped demo bundle, ~1 h on 2 CPU cores).
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=${BIN:-.venv/bin}
WORK=${WORK:-runs/demo-bundle}
DATA=${DATA:-$WORK/data}
CACHE=${CACHE:-$WORK/cache}
RUN=${RUN:-$WORK/train}
BUNDLE=${BUNDLE:-bundles/artemis-demo}
TRAIN_SCENES=${TRAIN_SCENES:-400}
TEST_SCENES=${TEST_SCENES:-60}
TRAIN_SEED=${TRAIN_SEED:-1}
TEST_SEED=${TEST_SEED:-2}
WORKERS=${WORKERS:-2}
STEPS_PERCEPTION=${STEPS_PERCEPTION:-1500}
STEPS_E2E=${STEPS_E2E:-3000}
BATCH_SIZE=${BATCH_SIZE:-16}
SEED=${SEED:-0}

step() { printf '\n== %s\n' "$*"; }

step "1/5 synthetic data ($TRAIN_SCENES train, $TEST_SCENES test scenes) -> $DATA"
"$BIN/artemis" world generate --out "$DATA" --split train --scenes "$TRAIN_SCENES" --seed "$TRAIN_SEED"
"$BIN/artemis" world generate --out "$DATA" --split test --scenes "$TEST_SCENES" --seed "$TEST_SEED"

step "2/5 feature cache -> $CACHE"
for split in train test; do
  "$BIN/artemis" cache --data "$DATA" --split "$split" --config demo --out "$CACHE" --workers "$WORKERS"
done

step "3/5 staged training -> $RUN"
"$BIN/artemis" train --data "$DATA" --split train --val-split test --config demo --out "$RUN" \
  --cache "$CACHE" --steps-perception "$STEPS_PERCEPTION" --steps-e2e "$STEPS_E2E" \
  --batch-size "$BATCH_SIZE" --seed "$SEED" $( [ -f "$RUN/checkpoints/last.pt" ] && echo --resume )
"$BIN/artemis" train plot "$RUN"

step "4/5 export -> $BUNDLE"
"$BIN/artemis" export --checkpoint "$RUN/checkpoints/end_to_end.pt" --out "$BUNDLE" \
  --data "synthetic train seed $TRAIN_SEED, $TRAIN_SCENES scenes" --force

step "5/5 evaluate on the held-out test split (and the constant-velocity baseline)"
"$BIN/artemis" eval --bundle "$BUNDLE" --data "$DATA" --split test --out "$WORK/eval/artemis" \
  --workers "$WORKERS" --cache "$WORK/metric-cache"
"$BIN/artemis" eval --planner constant-velocity --data "$DATA" --split test \
  --out "$WORK/eval/constant-velocity" --workers "$WORKERS" --cache "$WORK/metric-cache"
