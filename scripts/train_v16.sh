#!/usr/bin/env bash
# Reproduce pointr-terrain/16: v12's network, weights, sampler and fusion, bit for bit, with the veto widened, at the
# gap, threshold and widening (0-3 BEV pixels of 0.2 m) that the precision rule chooses together by v12's nested
# cross-validation (scripts/fusion_nested.py --veto-dilations 0,1,2,3 --rule precision; docs/model.md, v16 and v17).
# v16 is what a scan of x, y, z rows gets from a store whose default is v17 (the service's `latest_xyz`).
#   bash scripts/train_v16.sh     # ~25 min once runs/cv-v6-k8 has its fold models (train_v12.sh); resumable
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh  # B, widened_export
# v12's fold models (runs/, not in git): train_v12.sh makes what is missing
[ -f runs/cv-v6-k8/fusion_sweep_veto.json ] || bash scripts/train_v12.sh
widened_export runs/cv-v6-k8 16 model_store/pointr-terrain/12 "PoinTr-style terrain extension v16: v12's network, \
weights and sampler (v6's recipe: v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI \
pairs and future-frame targets of sequences 00-07, 8 neighbours per edge convolution; one point per 0.2 m voxel, then \
bucket FPS with kd-tree height 5). Its answer: the points with confidence >= THRESHOLD, plus the points of the \
label-free geometric baseline without its ray extension within GAP m (bird's-eye view) of one of them, and none of \
either on or within DILATION pixels (0.2 m each) of a pixel where the scan itself sees something that is not road. \
The gap, threshold and widening were chosen by nested cross-validation with the precision rule: among the settings \
that beat the full baseline by >= 5 % on every judged mean, the one with the highest observed acc (docs/model.md, v16)."
