#!/usr/bin/env bash
# Reproduce pointr-terrain/11: v10 (scripts/train_v10.sh, resumable) with a cheaper baseline in its fusion: the
# baseline's ray extension off (directions=none: the closed visible road only, ~30 ms less per scan), the gap
# and threshold chosen again by the same nested cross-validation (docs/model.md, v11). No training.
#   bash scripts/train_v11.sh       # ~10 min here once v9's runs exist
set -euo pipefail
cd "$(dirname "$0")/.."
# v9's fold models (runs/, not in git): train_v9.sh trains what is missing (and train_v8.sh before it)
[ -f runs/cv-v6-k8/inner3/fold2/ckpt_last.pt ] && [ -f runs/cv-v6-k8/final/ckpt_last.pt ] || bash scripts/train_v9.sh
B=.venv/bin
RUN=runs/cv-v6-k8
SUMMARY=$RUN/summary_fusion_norays.json
[ -f "$SUMMARY" ] || OMP_NUM_THREADS=2 $B/python scripts/fusion_nested.py "$RUN" --gaps 0,0.4,0.8,1.2,1.6 \
  --thresholds 0.05:0.3:0.01 --baseline directions=none --sweep-out fusion_sweep_norays.json --summary "$SUMMARY"
read -r thr gap < <($B/python -c "import json; s = json.load(open('$SUMMARY')); \
print(s['final_threshold'], s['final_gap_m'])")
[ -d model_store/pointr-terrain/11 ] || $B/terrain-model export --checkpoint "$RUN/final/ckpt_last.pt" \
  --store model_store --version 11 --confidence-threshold "$thr" --fusion-gap-m "$gap" \
  --fusion-baseline directions=none --metrics "$SUMMARY" --preprocess voxel_m=0.2 --preprocess bucket_height=5 \
  --description "PoinTr-style terrain extension v11: v9's network, weights and sampler (v6's recipe: v2 \
fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs and future-frame targets of \
sequences 00-07, 8 neighbours per edge convolution; one point per 0.2 m voxel, then bucket FPS with kd-tree height \
5). Its answer: the points with confidence >= $thr, plus the points of the label-free geometric baseline without \
its ray extension (the closed visible road) within $gap m (bird's-eye view) of one of them. The gap and threshold \
were chosen together by nested cross-validation against the full baseline (docs/model.md, v11)."
