#!/usr/bin/env bash
# Reproduce pointr-terrain/13: v6's recipe (v9's network: 8 neighbours per edge convolution) with one more input,
# each point's intensity relative to the sampled points' mean, in the BEV pillar encoder (ModelConfig.bev_intensity;
# its weights grown from zero over v2's); 30 % of the training items lose their intensities (relative intensity 1
# everywhere), so that a scan of x, y, z is answered too (PreprocessSpec.missing_intensity="ones"). Fused and
# vetoed as v12 is, with the gap and threshold chosen by the same nested cross-validation (docs/model.md, v13).
# Resumable: every training skips what is on disk.
#   bash scripts/train_v13.sh              # ~20 min of outer folds, ~50 of inner ones, ~12 of scoring here
#   STAGES=folds bash scripts/train_v13.sh   # only the 4 outer folds (an ablation's look: scripts/score_fixed.py)
set -euo pipefail
cd "$(dirname "$0")/.."
STAGES=${STAGES:-all}
MODEL="k_group=8 bev_intensity=true"
DROPOUT=(--intensity-dropout 0.3)
RUN=runs/cv-v13-intdrop
# 1. the 4 outer folds and the final model (on all 8 sequences)
RUN=cv-v13-intdrop MODEL="$MODEL" CV_EXTRA="${DROPOUT[*]}" STAGES=$([ "$STAGES" = folds ] && echo folds || echo all) \
  bash scripts/train_v4.sh
[ "$STAGES" = folds ] && exit 0
source scripts/real_mix.sh
PAIRS=(00,01 02,03 04,05 06,07)

# 2. inner folds: for each outer fold i, the recipe on 2 of its 3 training pairs, scored on the third
inner() {  # inner OUTER_FOLD INNER_FOLD
  local i=$1 j=$2 folds=() p
  for p in "${!PAIRS[@]}"; do [ "$p" = "$i" ] || folds+=("${PAIRS[$p]}"); done
  FOLDS=$(IFS=/; echo "${folds[*]}") real_mix_cv cache/synth-kitti-train "$RUN/inner$i" --model k_group=8 \
    --model bev_intensity=true "${DROPOUT[@]}" --only "$j" --figures 0 > "$RUN/inner$i-fold$j.log" 2>&1
}
jobs=()
for i in 0 1 2 3; do for j in 0 1 2; do jobs+=("$i $j"); done; done
for ((n = 0; n < ${#jobs[@]}; n += 2)); do  # two at a time, one torch thread each
  inner ${jobs[$n]} & a=$!
  inner ${jobs[$((n + 1))]} & b=$!
  wait $a; wait $b
done

# 3. gap and threshold by nested cross-validation, v12's rule (no baseline rays, the seen-nonroad veto)
SUMMARY=$RUN/summary_fusion_veto.json
[ -f "$SUMMARY" ] || OMP_NUM_THREADS=2 $B/python scripts/fusion_nested.py "$RUN" --gaps 0,0.4,0.8,1.2,1.6 \
  --thresholds 0.05:0.3:0.01 --baseline directions=none --veto seen-nonroad --sweep-out fusion_sweep_veto.json \
  --summary "$SUMMARY"
read -r thr gap < <($B/python -c "import json; s = json.load(open('$SUMMARY')); \
print(s['final_threshold'], s['final_gap_m'])")

# 4. the final model as version 13 (its manifest's preprocess takes the intensity from the model's config)
[ -d model_store/pointr-terrain/13 ] || $B/terrain-model export --checkpoint "$RUN/final/ckpt_last.pt" \
  --store model_store --version 13 --confidence-threshold "$thr" --fusion-gap-m "$gap" \
  --fusion-baseline directions=none --fusion-veto seen-nonroad --metrics "$SUMMARY" \
  --preprocess voxel_m=0.2 --preprocess bucket_height=5 --preprocess missing_intensity=ones \
  --description "PoinTr-style terrain extension v13: v12's recipe, fusion and veto with one more network input, \
each point's intensity relative to the sampled points' mean (a scan of x, y, z alone reads 1 everywhere, as 30 % of \
its training items did; 8 neighbours per edge \
convolution; v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs and future-frame \
targets of sequences 00-07; one point per 0.2 m voxel, then bucket FPS with kd-tree height 5). Its answer: the \
points with confidence >= $thr, plus the label-free baseline's closed visible road within $gap m of one of them, \
none on a pixel where the scan sees something that is not road. Gap and threshold by nested cross-validation \
(docs/model.md, v13)."
