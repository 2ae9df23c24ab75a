#!/usr/bin/env bash
# Reproduce pointr-terrain/13: v12's network and weights (bit for bit, taken from the store) run with test-time
# mirroring (terrain/model/mirror.py: the network also answers the y-mirrored scan, and each point's confidence is
# averaged with the other view's best within 2 BEV pixels), fused and vetoed as v12, its gap and threshold chosen
# again by the same nested cross-validation (docs/model.md, v13). No training beyond v9's fold models.
#   bash scripts/train_v13.sh       # ~20 min here once v9's fold models exist (train_v9.sh STAGES=inner: ~1 h)
set -euo pipefail
cd "$(dirname "$0")/.."
B=.venv/bin
RUN=runs/cv-v6-k8
# v9's outer and inner fold models (runs/, not in git): the outer folds from train_v4.sh's recipe, the inner ones
# from train_v9.sh (STAGES=inner trains only those)
[ -f "$RUN/fold3/ckpt_last.pt" ] || RUN=cv-v6-k8 MODEL="k_group=8" STAGES=folds bash scripts/train_v4.sh
[ -f "$RUN/inner3/fold2/ckpt_last.pt" ] || STAGES=inner bash scripts/train_v9.sh
SUMMARY=$RUN/summary_fusion_veto_mirror.json
[ -f "$SUMMARY" ] || OMP_NUM_THREADS=2 $B/python scripts/fusion_nested.py "$RUN" --gaps 0,0.4,0.8,1.2,1.6 \
  --thresholds 0.05:0.3:0.01 --baseline directions=none --veto seen-nonroad --mirror-support-px 2 \
  --sweep-out fusion_sweep_veto_mirror.json --summary "$SUMMARY"
read -r thr gap < <($B/python -c "import json; s = json.load(open('$SUMMARY')); \
print(s['final_threshold'], s['final_gap_m'])")
[ -d model_store/pointr-terrain/13 ] || $B/terrain-model export --network-from model_store/pointr-terrain/12 \
  --store model_store --version 13 --confidence-threshold "$thr" --fusion-gap-m "$gap" \
  --fusion-baseline directions=none --fusion-veto seen-nonroad --mirror-support-px 2 --metrics "$SUMMARY" \
  --preprocess voxel_m=0.2 --preprocess bucket_height=5 \
  --description "PoinTr-style terrain extension v13: v12's network and weights (v9's; v6's recipe: v2 fine-tuned \
600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs and future-frame targets of sequences 00-07, \
8 neighbours per edge convolution; one point per 0.2 m voxel, then bucket FPS with kd-tree height 5), run with \
test-time mirroring: the network also answers the scan mirrored y -> -y, and every point of either view gets the \
confidence (its own + the other view's best within 2 BEV pixels) / 2. Its answer: both views' points with that \
confidence >= $thr, plus the label-free baseline's points (no ray extension) within $gap m of one of them, and none \
of either on a pixel where the scan itself sees something that is not road. The gap and threshold were chosen \
together by nested cross-validation against the full baseline (docs/model.md, v13)."
