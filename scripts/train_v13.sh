#!/usr/bin/env bash
# Reproduce pointr-terrain/13: v12's recipe, fusion and veto with a network that also takes each sampled point's
# relative intensity (ModelConfig.bev_intensity, PreprocessSpec.intensity). Its gap and threshold are chosen by
# the same nested cross-validation as v12's (docs/model.md, v13). v13 needs x, y, z, intensity rows; a scan of
# x, y, z rows goes to v12 (the service's `latest_xyz`, docs/contracts.md).
#   bash scripts/train_v13.sh     # resumable: every training skips what is on disk; ~2 h here from nothing
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh  # B, fused_nested_export
RUN=runs/cv-v13-int
MODEL="k_group=8 bev_intensity=true"
# 1. the 4 outer folds and the final run on all 8 sequences (v6's recipe with the intensity input; ~35 min)
RUN=cv-v13-int MODEL="$MODEL" bash scripts/train_v4.sh
# 2. the 12 inner trainings of v9's nested cross-validation (~52 min)
STAGES=inner INNER_RUN=$RUN INNER_MODEL="$MODEL" bash scripts/train_v9.sh
# 3. gap and threshold by nested cross-validation against the full baseline, v12's grid (~8 min), the export
fused_nested_export "$RUN" 13 "PoinTr-style terrain extension v13: v12's recipe (v2 fine-tuned 600 steps x 8 on KITTI-like \
synthetic worlds + real SemanticKITTI pairs and future-frame targets of sequences 00-07, 8 neighbours per edge \
convolution; one point per 0.2 m voxel, then bucket FPS with kd-tree height 5) with each sampled point's intensity \
relative to the sample's mean as a fourth input column (it needs rows of x, y, z, intensity). Its answer: the \
points with confidence >= THRESHOLD, plus the points of the label-free geometric baseline without its ray extension \
within GAP m (bird's-eye view) of one of them, and none of either on a pixel where the scan itself sees something \
that is not road. The gap and threshold were chosen together by nested cross-validation against the full \
baseline (docs/model.md, v13)."
