#!/usr/bin/env bash
# Reproduce pointr-terrain/7: v6's network and weights (scripts/train_v6.sh, resumable; it skips what is
# done) served with a cheaper sampler: one point per 0.2 m voxel (v5, v6: 0.1 m) and fpsample's kd-tree
# height 5 (before: 7). Preprocessing ~0.7x (scripts/rescore_variants.py on v6's folds); the quality was
# scored on v6's fold models before shipping (docs/model.md, v7), and v7's manifest carries those scores.
#   bash scripts/train_v7.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/train_v6.sh
source scripts/real_mix.sh
RUN=runs/cv-v6-k8
$B/python scripts/rescore_sampler.py "$RUN" --voxel-m 0.2 --bucket-height 5 --summary "$RUN/summary_voxel_0.2_h5.json"
real_mix_export "$RUN" 7 "$RUN/summary_voxel_0.2_h5.json" "PoinTr-style terrain extension v7: v6's network and weights (v4's recipe with 8 neighbours per edge convolution: v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs and real future-frame targets of sequences 00-07; docs/model.md) served with a cheaper sampler: one point per 0.2 m voxel, then bucket FPS with kd-tree height 5 (preprocessing ~0.7x v6's); threshold THRESHOLD chosen on those sequences; cross-validation rescored with this sampler." \
  --preprocess voxel_m=0.2 --preprocess bucket_height=5
