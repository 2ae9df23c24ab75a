#!/usr/bin/env bash
# Reproduce pointr-terrain/4 from nothing but ../shared/data and the shipped v2: data, real pairs, the
# 4-fold cross-validation over real sequences, the final run on all of them, the export.
#   bash scripts/train_v4.sh            # resumable: rerun after an interruption and it continues
#   STAGES=first bash scripts/train_v4.sh   # only the first two folds (0 and 3): an ablation's first look
# RUN, MODEL (ModelConfig overrides, space-separated KEY=VALUE) and EXTRA (more training caches,
# space-separated PATH[:seq=..][:repeat=N]) make it another recipe, exported nothing: the ablations in
# scripts/train_v5.sh's header.
# Every step skips what is already on disk (generated sequences, cache samples, training checkpoints,
# finished folds). Two folds train at a time with one torch thread each: on two shared cores,
# single-thread processes degrade gracefully when something else runs, 2-thread OpenMP does not.
# v3's recipe with the KITTI-like synthetic worlds in place of the default ones (docs/model.md, v4).
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${RUN:-cv-v4-kitti}
STAGES=${STAGES:-all}
CV_ARGS=()
for kv in ${MODEL:-}; do CV_ARGS+=(--model "$kv"); done
for c in ${EXTRA:-}; do CV_ARGS+=(--extra-train-cache "$c"); done
B=.venv/bin
[ -x "$B/terrain-model" ] || bash scripts/dev.sh setup
MINI=../shared/data/semantic-kitti-mini
LONG=../shared/data/semantic-kitti-long

# 1. data: KITTI-like synthetic worlds (--profile kitti) for training, the default worlds' held-out set
# (synth-val, as v2 and v3 were scored on), the plain real targets, the real pairs (docs/data.md)
$B/terrain-data synth --out data/synth-kitti-train --sequences 64 --frames 6 --seed 0 --profile kitti
$B/terrain-data synth --out data/synth-val --sequences 12 --frames 4 --seed 1000
$B/terrain-data targets --root data/synth-kitti-train --out cache/synth-kitti-train
$B/terrain-data targets --root data/synth-val --out cache/synth-val
$B/terrain-data targets --root "$MINI" --out cache/real
$B/terrain-data targets --root "$LONG" --out cache/real-long
$B/terrain-data real-pairs --root "$MINI" --out cache/real-pairs --variants 6
$B/terrain-data real-pairs --root "$LONG" --out cache/real-long-pairs --variants 4

mkdir -p runs
# 2. the recipe, on 4 folds of 2 real sequences and then on all 8 (runs/cv-v4-kitti/final)
cv() {
  $B/terrain-model crossval --folds 00,01/02,03/04,05/06,07 \
    --train-cache cache/synth-kitti-train \
    --extra-train-cache cache/real-pairs --extra-train-cache cache/real-long-pairs \
    --extra-train-cache cache/real:repeat=2 --extra-train-cache cache/real-long \
    --eval-cache cache/real --val-cache cache/synth-val \
    --init-from model_store/pointr-terrain/2 --steps 600 --batch-size 8 --lr 3e-4 \
    --out "runs/$RUN" --final --threads 1 "${CV_ARGS[@]}" "$@"
}
cv --only 0 > "runs/$RUN-fold0.log" 2>&1 & cv --only 3 > "runs/$RUN-fold3.log" 2>&1 & wait
[ "$STAGES" = first ] && { cv --only 0,3 > /dev/null; exit 0; }  # the folds' table in runs/$RUN/crossval.md
cv --only 1 > "runs/$RUN-fold1.log" 2>&1 & cv --only 2 > "runs/$RUN-fold2.log" 2>&1 & wait
cv --only final --threads 2
cv   # every fold finished: rewrites runs/$RUN/crossval.md

# 3. export with the threshold the final run chose on its training sequences
THR=$($B/python -c "import json; print(json.load(open('runs/$RUN/crossval.json'))['runs']['final']['threshold'])")
DESCRIPTION="PoinTr-style terrain extension v4: v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds (terrain-data synth --profile kitti: narrow streets, curbs, sidewalks, verges, parked cars, vegetation, the KITTI beam table) + real SemanticKITTI pairs (virtual occluders, range truncation, branch removal) and real future-frame targets of sequences 00-07; threshold $THR chosen on those sequences; cross-validated on whole held-out sequences (docs/model.md)."
if [ "$RUN" = cv-v4-kitti ] && [ ! -d model_store/pointr-terrain/4 ]; then
  $B/terrain-model export --checkpoint "runs/$RUN/final/ckpt_last.pt" --store model_store --version 4 \
    --confidence-threshold "$THR" --metrics "runs/$RUN/summary.json" --description "$DESCRIPTION"
fi
