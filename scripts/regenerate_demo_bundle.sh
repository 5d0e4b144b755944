#!/usr/bin/env bash
# Regenerate bundles/artemis-demo from scratch: data -> cache -> train -> evaluate -> export.
# Every knob is an environment variable; the defaults are the shipped demo bundle's schedule
# (its checkpoint is step 2200 of this 600 + 3400-step run, stopped for time). About
# 65 min of wall time on an otherwise idle 2-core machine: ~20 min data, ~3 min cache,
# ~30 min training at ~0.45 s/step, ~10 min evaluation and export).
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=${BIN:-.venv/bin}
WORK=${WORK:-runs/demo-bundle}
DATA=${DATA:-$WORK/data}
CACHE=${CACHE:-$WORK/cache}
RUN=${RUN:-$WORK/train}
EVAL=${EVAL:-$WORK/eval}
BUNDLE=${BUNDLE:-bundles/artemis-demo}
TRAIN_SCENES=${TRAIN_SCENES:-240}
TEST_SCENES=${TEST_SCENES:-40}
TRAIN_SEED=${TRAIN_SEED:-1}
TEST_SEED=${TEST_SEED:-2}
WORKERS=${WORKERS:-2}
STEPS_PERCEPTION=${STEPS_PERCEPTION:-600}
STEPS_E2E=${STEPS_E2E:-3400}
BATCH_SIZE=${BATCH_SIZE:-16}
SEED=${SEED:-0}

step() { printf '\n== %s\n' "$*"; }

step "1/5 synthetic data ($TRAIN_SCENES train, $TEST_SCENES test logs) -> $DATA"
[ -d "$DATA/navsim_logs/train" ] || "$BIN/artemis" world generate --out "$DATA" --split train --scenes "$TRAIN_SCENES" --seed "$TRAIN_SEED" --workers "$WORKERS"
[ -d "$DATA/navsim_logs/test" ] || "$BIN/artemis" world generate --out "$DATA" --split test --scenes "$TEST_SCENES" --seed "$TEST_SEED" --workers "$WORKERS"

step "2/5 feature cache (navtrain filter: 4 + 10 frames, a window at every frame) -> $CACHE"
for split in train test; do
  "$BIN/artemis" cache --data "$DATA" --split "$split" --config demo --out "$CACHE" --workers "$WORKERS" --no-progress
done

step "3/5 staged training -> $RUN"
"$BIN/artemis" train --data "$DATA" --split train --val-split test --config demo --out "$RUN" \
  --cache "$CACHE" --steps-perception "$STEPS_PERCEPTION" --steps-e2e "$STEPS_E2E" \
  --batch-size "$BATCH_SIZE" --seed "$SEED" --val-every 400 --checkpoint-every 200 --no-progress \
  $( [ -f "$RUN/checkpoints/last.pt" ] && echo --resume )
"$BIN/artemis" train plot "$RUN"

step "4/5 evaluate on the held-out test split (PDMS / EPDMS, open-loop ADE/FDE)"
METRIC_CACHE=${METRIC_CACHE:-$WORK/metric-cache}
"$BIN/artemis" eval --checkpoint "$RUN/checkpoints/end_to_end.pt" --data "$DATA" --split test --out "$EVAL/artemis" \
  --cache "$METRIC_CACHE" --workers "$WORKERS" --no-progress
for planner in constant-velocity human pdm-closed ego-mlp; do
  "$BIN/artemis" eval --planner "$planner" --data "$DATA" --split test --train-split train --out "$EVAL/$planner" \
    --cache "$METRIC_CACHE" --workers "$WORKERS" --no-progress
done
"$BIN/python" scripts/demo_bundle_scores.py --run "$RUN" --cache "$CACHE" --split test \
  --eval artemis="$EVAL/artemis" --eval constant_velocity="$EVAL/constant-velocity" \
  --eval human="$EVAL/human" --eval pdm_closed="$EVAL/pdm-closed" --eval ego_mlp="$EVAL/ego-mlp" \
  --out "$WORK/scores.json"

step "5/5 export -> $BUNDLE (the figures above go into its manifest)"
"$BIN/artemis" export --checkpoint "$RUN/checkpoints/end_to_end.pt" --out "$BUNDLE" \
  --name artemis-demo --data "synthetic: train seed $TRAIN_SEED ($TRAIN_SCENES logs), test seed $TEST_SEED ($TEST_SCENES logs)" \
  --scores "$WORK/scores.json" --force
"$BIN/artemis" eval --bundle "$BUNDLE" --data "$DATA" --split test --out "$EVAL/bundle" \
  --cache "$METRIC_CACHE" --workers "$WORKERS" --no-progress
