#!/usr/bin/env bash
# Reproduce pointr-terrain/17: v13's network (the intensity input), weights, sampler and fusion, bit for bit, with the
# veto widened, at the gap, threshold and widening (0-3 BEV pixels of 0.2 m) that the precision rule chooses together
# by v13's nested cross-validation (scripts/fusion_nested.py --veto-dilations 0,1,2,3 --rule precision; docs/model.md,
# v16 and v17). It needs x, y, z, intensity rows; a scan of x, y, z rows goes to v16 (`latest_xyz`).
#   bash scripts/train_v17.sh     # ~25 min once runs/cv-v13-int has its fold models (train_v13.sh); resumable
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh  # B, widened_export
# v13's fold models (runs/, not in git): train_v13.sh makes what is missing
[ -f runs/cv-v13-int/fusion_sweep_veto.json ] || bash scripts/train_v13.sh
[ -d model_store/pointr-terrain/16 ] || bash scripts/train_v16.sh  # the x, y, z version beside it
widened_export runs/cv-v13-int 17 model_store/pointr-terrain/13 "PoinTr-style terrain extension v17: v13's network, \
weights and sampler (v12's recipe with each sampled point's intensity relative to the sample's mean as a fourth input \
column; it needs rows of x, y, z, intensity; one point per 0.2 m voxel, then bucket FPS with kd-tree height 5). Its \
answer: the points with confidence >= THRESHOLD, plus the points of the label-free geometric baseline without its ray \
extension within GAP m (bird's-eye view) of one of them, and none of either on or within DILATION pixels (0.2 m each) \
of a pixel where the scan itself sees something that is not road. The gap, threshold and widening were chosen by \
nested cross-validation with the precision rule: among the settings that beat the full baseline by >= 5 % on every \
judged mean, the one with the highest observed acc (docs/model.md, v17)."
