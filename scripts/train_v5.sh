#!/usr/bin/env bash
# Reproduce pointr-terrain/5: v4's recipe and data (scripts/train_v4.sh) with one more BEV input channel,
# ray-traced free space (ModelConfig.bev_free_space, terrain/model/queries.py FreeSpace). It starts from
# v2's weights with the new channel's weights at zero, so step 0 computes exactly what v2 does.
#   bash scripts/train_v5.sh                 # resumable
#   STAGES=first bash scripts/train_v5.sh    # folds 0 and 3 only: the ablation against v4's same folds
set -euo pipefail
cd "$(dirname "$0")/.."
export RUN=cv-v5-freespace VERSION=5 MODEL="bev_free_space=true"
export DESCRIPTION='PoinTr-style terrain extension v5: v4 with a ray-traced free-space channel in the BEV encoder (how many of the scan'"'"'s rays pass over each cell: seen-and-empty against never seen); v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs (virtual occluders, range truncation, branch removal) and real future-frame targets of sequences 00-07; threshold $THR chosen on those sequences; cross-validated on whole held-out sequences (docs/model.md).'
exec bash scripts/train_v4.sh "$@"
