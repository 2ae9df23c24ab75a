#!/usr/bin/env bash
# Reproduce pointr-terrain/5: v4's recipe and data (scripts/train_v4.sh) with two more inputs of the BEV
# encoder (docs/model.md, v5):
# - ray-traced free space: how many of the scan's rays pass over each cell (ModelConfig.bev_free_space,
#   terrain/model/queries.py FreeSpace), which tells "seen and empty" from "never seen";
# - ground-relative height: every point's height above the lowest return within one cell around it
#   (ModelConfig.bev_ground_relative, height_above_ground), which means the same on a slope.
# It starts from v2's weights with both new inputs' weights at zero (step 0 computes what v2 does), and
# ships with voxel thinning before FPS (voxel_m = 0.1: half the sampling time, quality unchanged,
# scripts/rescore_sampler.py).
#   bash scripts/train_v5.sh                 # resumable
#   STAGES=first bash scripts/train_v5.sh    # folds 0 and 3 only: the ablation against v4's same folds
# The free-space channel alone was ablated with
#   RUN=cv-abl-freespace MODEL="bev_free_space=true" STAGES=first bash scripts/train_v4.sh
set -euo pipefail
cd "$(dirname "$0")/.."
export RUN=cv-v5-ground VERSION=5 MODEL="bev_free_space=true bev_ground_relative=true" PREPROCESS="voxel_m=0.1"
export DESCRIPTION='PoinTr-style terrain extension v5: v4 with two more BEV inputs, a ray-traced free-space channel (how many rays pass over each cell: seen-and-empty against never seen) and every point'"'"'s height above the lowest return nearby (ground-relative), and voxel thinning (0.1 m) before FPS; v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs (virtual occluders, range truncation, branch removal) and real future-frame targets of sequences 00-07; threshold $THR chosen on those sequences; cross-validated on whole held-out sequences (docs/model.md).'
exec bash scripts/train_v4.sh "$@"
