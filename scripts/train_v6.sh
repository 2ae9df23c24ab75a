#!/usr/bin/env bash
# Reproduce pointr-terrain/6: v5 (scripts/train_v5.sh: v4's recipe with the ray-traced free-space channel)
# plus a ground-relative height input: every point's height above the lowest return within one BEV cell
# around it (ModelConfig.bev_ground_relative, terrain/model/queries.py height_above_ground). It starts
# from v2's weights with both new inputs' weights at zero, so step 0 computes exactly what v2 does.
#   bash scripts/train_v6.sh                 # resumable
#   STAGES=first bash scripts/train_v6.sh    # folds 0 and 3 only: the ablation against v4's and v5's
set -euo pipefail
cd "$(dirname "$0")/.."
export RUN=cv-v6-ground VERSION=6 MODEL="bev_free_space=true bev_ground_relative=true"
export DESCRIPTION='PoinTr-style terrain extension v6: v4 with two more BEV inputs, a ray-traced free-space channel (how many rays pass over each cell: seen-and-empty against never seen) and every point'"'"'s height above the lowest return nearby (ground-relative); v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs (virtual occluders, range truncation, branch removal) and real future-frame targets of sequences 00-07; threshold $THR chosen on those sequences; cross-validated on whole held-out sequences (docs/model.md).'
exec bash scripts/train_v4.sh "$@"
