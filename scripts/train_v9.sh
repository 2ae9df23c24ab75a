#!/usr/bin/env bash
# Reproduce pointr-terrain/9: v8's network and weights (scripts/train_v8.sh, resumable; it skips what is
# done) with its confidence threshold chosen by nested cross-validation instead of on its own training
# sequences (where every fold model is overconfident: docs/model.md, v9).
#   bash scripts/train_v9.sh              # resumable: every training skips what is on disk
#   STAGES=inner bash scripts/train_v9.sh   # only the 12 inner trainings
#   STAGES=inner INNER_RUN=runs/cv-v13-int INNER_MODEL="k_group=8 bev_intensity=true" bash scripts/train_v9.sh
#                                           # another recipe's inner folds (its outer folds from train_v4.sh)
# 1. inner folds: for each outer fold i of runs/cv-v6-k8 (test 00,01 / 02,03 / 04,05 / 06,07), the same recipe
#    trains on 2 of the fold's 3 training pairs and is scored on the third (runs/cv-v6-k8/inner{i}), so the
#    outer test pair reaches no training and no threshold choice;
# 2. every inner model's held-out operating curve, as served (0.2 m voxels, h = 5), beside the baseline
#    (scripts/heldout_sweep.py); outer fold i's threshold is the one whose curve beats the baseline by the
#    widest margin on the worst of the eight metrics (scripts/nested_threshold.py), and fold i's model is
#    scored at it on its own test pair;
# 3. the final model (trained on all 8) takes the same rule applied to the 4 outer folds' curves.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh
STAGES=${STAGES:-all}
# the inner folds need only v2 and the data; the rest needs v8 (its final run and export)
[ "$STAGES" = inner ] || { [ -f runs/cv-v6-k8/final/ckpt_last.pt ] && [ -d model_store/pointr-terrain/8 ]; } \
  || bash scripts/train_v8.sh
RUN=runs/cv-v6-k8
MODEL_ARGS=(--model k_group=8)
if [ "$STAGES" = inner ]; then  # another recipe's inner folds: INNER_RUN, INNER_MODEL (ModelConfig KEY=VALUE ...)
  RUN=${INNER_RUN:-$RUN}
  if [ -n "${INNER_MODEL:-}" ]; then MODEL_ARGS=(); for kv in $INNER_MODEL; do MODEL_ARGS+=(--model "$kv"); done; fi
fi
PAIRS=(00,01 02,03 04,05 06,07)

inner() {  # inner OUTER_FOLD INNER_FOLD: one inner training, resumable
  local i=$1 j=$2 folds=() p
  for p in "${!PAIRS[@]}"; do [ "$p" = "$i" ] || folds+=("${PAIRS[$p]}"); done
  FOLDS=$(IFS=/; echo "${folds[*]}") real_mix_cv cache/synth-kitti-train "$RUN/inner$i" "${MODEL_ARGS[@]}" \
    --only "$j" --figures 0 > "$RUN/inner$i-fold$j.log" 2>&1
}
jobs=()
for i in 0 1 2 3; do for j in 0 1 2; do jobs+=("$i $j"); done; done
for ((n = 0; n < ${#jobs[@]}; n += 2)); do  # two at a time, one torch thread each
  inner ${jobs[$n]} & a=$!
  inner ${jobs[$((n + 1))]} & b=$!
  wait $a; wait $b
done
[ "$STAGES" = inner ] && exit 0

# 2. held-out curves on a fine grid, as served, for the inner folds and the outer folds
SWEEP=heldout_sweep_fine.json
GRID=0.05:0.3:0.01
SERVED=(--voxel-m 0.2 --bucket-height 5 --thresholds "$GRID" --out)
for i in 0 1 2 3; do
  [ -f "$RUN/inner$i/$SWEEP" ] || $B/python scripts/heldout_sweep.py "$RUN/inner$i" "${SERVED[@]}" "$RUN/inner$i/$SWEEP"
done
[ -f "$RUN/$SWEEP" ] || $B/python scripts/heldout_sweep.py "$RUN" "${SERVED[@]}" "$RUN/$SWEEP"
$B/python scripts/nested_threshold.py "$RUN" --sweep "$SWEEP" --summary "$RUN/summary_nested.json"

# 3. v8's weights and sampler with the nested threshold, as version 9
thr=$($B/python -c "import json; print(json.load(open('$RUN/summary_nested.json'))['final_threshold'])")
[ -d model_store/pointr-terrain/9 ] || $B/terrain-model export --checkpoint "$RUN/final/ckpt_last.pt" \
  --store model_store --version 9 --confidence-threshold "$thr" --metrics "$RUN/summary_nested.json" \
  --preprocess voxel_m=0.2 --preprocess bucket_height=5 --description "PoinTr-style terrain extension v9: \
v8's network, weights and sampler (v6's recipe: v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real \
SemanticKITTI pairs and future-frame targets of sequences 00-07, 8 neighbours per edge convolution; one point per \
0.2 m voxel, then bucket FPS with kd-tree height 5) with threshold $thr chosen by nested cross-validation: the \
threshold whose held-out curve beats the label-free baseline by the widest worst-metric margin (docs/model.md, v9)."
