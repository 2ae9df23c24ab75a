#!/usr/bin/env bash
# Reproduce pointr-terrain/4 from nothing but ../shared/data and the shipped v2: data, real pairs, the
# 4-fold cross-validation over real sequences, the final run on all of them, the export.
#   bash scripts/train_v4.sh            # resumable: rerun after an interruption and it continues
#   STAGES=first bash scripts/train_v4.sh   # only the first two folds (0 and 3): an ablation's first look
#   STAGES=folds SEED=1 ...                 # the four folds, no final run; SEED: another training seed
# RUN, MODEL (ModelConfig overrides, space-separated KEY=VALUE), CV_EXTRA (crossval options) and EXTRA (more training caches,
# space-separated PATH[:seq=..][:repeat=N]) make it another recipe, exported nothing: the ablations in
# scripts/train_v5.sh's header.
# v3's recipe (scripts/real_mix.sh) with the KITTI-like synthetic worlds in place of the default ones
# (docs/model.md, v4). Two folds train at a time with one torch thread each.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh
RUN=${RUN:-cv-v4-kitti}
STAGES=${STAGES:-all}
CV_ARGS=()
for kv in ${MODEL:-}; do CV_ARGS+=(--model "$kv"); done
for c in ${EXTRA:-}; do CV_ARGS+=(--extra-train-cache "$c"); done
[ -n "${SEED:-}" ] && CV_ARGS+=(--seed "$SEED")
for a in ${CV_EXTRA:-}; do CV_ARGS+=("$a"); done  # more crossval options, e.g. "--intensity-dropout 0.3"

# 1. data: KITTI-like synthetic worlds (--profile kitti) for training, and what v3 also has
real_mix_data synth-kitti-train --profile kitti

# 2. the recipe, on 4 folds of 2 real sequences and then on all 8 (runs/$RUN/final)
cv() { real_mix_cv cache/synth-kitti-train "runs/$RUN" "${CV_ARGS[@]}" "$@"; }
cv --only 0 > "runs/$RUN-fold0.log" 2>&1 & cv --only 3 > "runs/$RUN-fold3.log" 2>&1 & wait
[ "$STAGES" = first ] && { cv --only 0,3 > /dev/null; exit 0; }  # the folds' table in runs/$RUN/crossval.md
cv --only 1 > "runs/$RUN-fold1.log" 2>&1 & cv --only 2 > "runs/$RUN-fold2.log" 2>&1 & wait
[ "$STAGES" = folds ] && { cv --only 0,1,2,3 > /dev/null; exit 0; }
cv --only final --threads 2
cv   # every fold finished: rewrites runs/$RUN/crossval.md

# 3. export with the threshold the final run chose on its training sequences (the recipe as shipped only)
if [ "$RUN" = cv-v4-kitti ]; then
  real_mix_export "runs/$RUN" 4 "runs/$RUN/summary.json" "PoinTr-style terrain extension v4: v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds (terrain-data synth --profile kitti: narrow streets, curbs, sidewalks, verges, parked cars, vegetation, the KITTI beam table) + real SemanticKITTI pairs (virtual occluders, range truncation, branch removal) and real future-frame targets of sequences 00-07; threshold THRESHOLD chosen on those sequences; cross-validated on whole held-out sequences (docs/model.md)."
fi
