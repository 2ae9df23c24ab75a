#!/usr/bin/env bash
# Reproduce pointr-terrain/15: v13's network (the intensity input), weights, sampler, fusion and veto, bit for bit,
# at the gap and threshold that the precision rule chooses by v13's nested cross-validation (scripts/fusion_nested.py
# --rule precision: among the settings that beat the label-free baseline by >= 5 % on every judged mean of the inner
# folds, the one with the highest observed acc; docs/model.md, v14 and v15). It needs x, y, z, intensity rows; a
# scan of x, y, z rows goes to v14 (the service's `latest_xyz`, docs/contracts.md).
#   bash scripts/train_v15.sh     # seconds once runs/cv-v13-int has its curves (train_v13.sh); resumable
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh  # B, VETO_CURVES, precision_export
# v13's fold models and curves (runs/, not in git): train_v13.sh makes what is missing
[ -f "runs/cv-v13-int/$VETO_CURVES" ] || bash scripts/train_v13.sh
[ -d model_store/pointr-terrain/14 ] || bash scripts/train_v14.sh  # the x, y, z version beside it
precision_export runs/cv-v13-int 15 model_store/pointr-terrain/13 "PoinTr-style terrain extension v15: v13's network, \
weights and sampler (v12's recipe with each sampled point's intensity relative to the sample's mean as a fourth input \
column; it needs rows of x, y, z, intensity; one point per 0.2 m voxel, then bucket FPS with kd-tree height 5). Its \
answer: the points with confidence >= THRESHOLD, plus the points of the label-free geometric baseline without its ray \
extension within GAP m (bird's-eye view) of one of them, and none of either on a pixel where the scan itself sees \
something that is not road. The gap and threshold were chosen by nested cross-validation with the precision rule: \
among the settings that beat the full baseline by >= 5 % on every judged mean, the one with the highest observed acc \
(docs/model.md, v15)."
