#!/usr/bin/env bash
# Reproduce pointr-terrain/8: v7's weights, sampler and threshold (scripts/train_v7.sh, resumable; it is
# skipped once its rescoring is done) exported again with the exact block k-nearest-neighbour search of
# terrain/model/ops.py (`_knn_in_blocks`). Its outputs are v7's, bit for bit, on the 105 real frames of
# ../shared; the forward is ~0.9x (bench/results/model_v7_v8_paired.json). v7's scores therefore hold.
#   bash scripts/train_v8.sh
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh
RUN=runs/cv-v6-k8
[ -f "$RUN/summary_voxel_0.2_h5.json" ] || bash scripts/train_v7.sh
real_mix_export "$RUN" 8 "$RUN/summary_voxel_0.2_h5.json" "PoinTr-style terrain extension v8: v7 exported again with an exact block k-nearest-neighbour search in the grouper (same weights, sampler and threshold; outputs equal to v7's on every real frame checked, forward ~0.9x). v7: v6's network and weights (v4's recipe with 8 neighbours per edge convolution: v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs and real future-frame targets of sequences 00-07; docs/model.md) served with one point per 0.2 m voxel, then bucket FPS with kd-tree height 5; threshold THRESHOLD chosen on those sequences; cross-validation rescored with this sampler." \
  --preprocess voxel_m=0.2 --preprocess bucket_height=5
