#!/usr/bin/env bash
# Reproduce pointr-terrain/10: v9's network, weights and sampler (scripts/train_v9.sh, resumable: it skips what
# is done), its answer fused with the geometric baseline's points that a kept network point confirms
# (terrain_spec/fusion.py), the gap and the threshold chosen together by nested cross-validation on the same
# inner and outer fold models as v9's threshold (docs/model.md, v10).
#   bash scripts/train_v10.sh       # ~25 min here once v9's runs exist (every fold model run once per frame)
# 1. every outer and inner fold model is run once per held-out frame as served (0.2 m voxels, h = 5), the
#    baseline once per frame, and every (gap, threshold) of the grid is scored from those outputs
#    (gap 0 = the network alone, v9's grid of thresholds);
# 2. outer fold i is scored at the pair its inner curves choose (maximin, terrain/train/nested.py); the final
#    pair is the same rule on the outer folds' curves (scripts/fusion_nested.py).
set -euo pipefail
cd "$(dirname "$0")/.."
[ -d model_store/pointr-terrain/9 ] && [ -f runs/cv-v6-k8/inner3/fold2/ckpt_last.pt ] || bash scripts/train_v9.sh
B=.venv/bin
RUN=runs/cv-v6-k8
[ -f "$RUN/summary_fusion.json" ] || OMP_NUM_THREADS=2 $B/python scripts/fusion_nested.py "$RUN" \
  --gaps 0,0.4,0.8,1.2,1.6 --thresholds 0.05:0.3:0.01 --summary "$RUN/summary_fusion.json"
read -r thr gap < <($B/python -c "import json; s = json.load(open('$RUN/summary_fusion.json')); \
print(s['final_threshold'], s['final_gap_m'])")
[ -d model_store/pointr-terrain/10 ] || $B/terrain-model export --checkpoint "$RUN/final/ckpt_last.pt" \
  --store model_store --version 10 --confidence-threshold "$thr" --fusion-gap-m "$gap" \
  --metrics "$RUN/summary_fusion.json" --preprocess voxel_m=0.2 --preprocess bucket_height=5 \
  --description "PoinTr-style terrain extension v10: v9's network, weights and sampler (v6's recipe: v2 \
fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs and future-frame targets of \
sequences 00-07, 8 neighbours per edge convolution; one point per 0.2 m voxel, then bucket FPS with kd-tree height \
5). Its answer: the points with confidence >= $thr, plus the label-free geometric baseline's points within $gap m \
(bird's-eye view) of one of them. The gap and threshold were chosen together by nested cross-validation: the pair \
whose held-out curve beats the baseline by the widest worst-metric margin (docs/model.md, v10)."
