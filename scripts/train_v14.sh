#!/usr/bin/env bash
# Reproduce pointr-terrain/14: v12's network, weights, sampler, fusion and veto, bit for bit, at the gap and
# threshold that the precision rule chooses by v12's nested cross-validation (scripts/fusion_nested.py --rule
# precision: among the settings that beat the label-free baseline by >= 5 % on every judged mean of the inner
# folds, the one with the highest observed acc; docs/model.md, v14 and v15). v14 is what a scan of x, y, z rows
# gets from a store whose default is v15 (the service's `latest_xyz`).
#   bash scripts/train_v14.sh     # seconds once runs/cv-v6-k8 has its curves (train_v12.sh); resumable
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh  # B, VETO_CURVES, precision_export
# v12's fold models and curves (runs/, not in git): train_v12.sh makes what is missing
[ -f "runs/cv-v6-k8/$VETO_CURVES" ] || bash scripts/train_v12.sh
precision_export runs/cv-v6-k8 14 model_store/pointr-terrain/12 "PoinTr-style terrain extension v14: v12's network, \
weights and sampler (v6's recipe: v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI \
pairs and future-frame targets of sequences 00-07, 8 neighbours per edge convolution; one point per 0.2 m voxel, then \
bucket FPS with kd-tree height 5). Its answer: the points with confidence >= THRESHOLD, plus the points of the \
label-free geometric baseline without its ray extension within GAP m (bird's-eye view) of one of them, and none of \
either on a pixel where the scan itself sees something that is not road. The gap and threshold were chosen by nested \
cross-validation with the precision rule: among the settings that beat the full baseline by >= 5 % on every judged \
mean, the one with the highest observed acc (docs/model.md, v14)."
