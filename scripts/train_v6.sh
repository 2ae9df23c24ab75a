#!/usr/bin/env bash
# Reproduce pointr-terrain/6: v4's recipe (scripts/train_v4.sh: v2 fine-tuned on KITTI-like worlds and the
# real pairs, cross-validated over whole held-out sequences) with 8 instead of 16 neighbours in the DGCNN
# grouper's edge convolutions (ModelConfig.k_group; no weight changes shape, train.SHAPE_FREE_KEYS), served
# with v5's voxel thinning before FPS. The forward is ~17 % faster (scripts/rescore_variants.py) at v4's
# quality (docs/model.md, v6). Resumable: rerun after an interruption and it continues.
#   bash scripts/train_v6.sh
# The candidates it was chosen from (folds 0 and 3 each, exported nothing):
#   RUN=cv-v6-k8p3072 MODEL="k_group=8 n_points=3072" STAGES=first bash scripts/train_v4.sh
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=cv-v6-k8 MODEL="k_group=8" bash scripts/train_v4.sh
source scripts/real_mix.sh
RUN=runs/cv-v6-k8
$B/python scripts/rescore_sampler.py "$RUN" --voxel-m 0.1 --summary "$RUN/summary_voxel_0.1.json"
real_mix_export "$RUN" 6 "$RUN/summary_voxel_0.1.json" "PoinTr-style terrain extension v6: v4's recipe (v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs and real future-frame targets of sequences 00-07; docs/model.md) with 8 neighbours per edge convolution instead of 16 (a 17 % faster forward at v4's quality), served with voxel thinning (0.1 m) before farthest point sampling; threshold THRESHOLD chosen on those sequences; cross-validated on whole held-out sequences, rescored with the thinning." \
  --preprocess voxel_m=0.1
