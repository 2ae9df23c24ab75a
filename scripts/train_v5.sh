#!/usr/bin/env bash
# Reproduce pointr-terrain/5: v4's network and weights (scripts/train_v4.sh, resumable; it skips what is
# done) served with voxel thinning before FPS (PreprocessSpec.voxel_m = 0.1). Thinning makes
# preprocessing 8 % faster (bench/bench_sampler.py); its quality was scored on v4's fold models before
# shipping (scripts/rescore_sampler.py, docs/performance.md), and v5's manifest carries those scores.
#   bash scripts/train_v5.sh
# The two input ablations of docs/model.md (v5 section) are train_v4.sh runs that export nothing:
#   RUN=cv-abl-freespace MODEL="bev_free_space=true" STAGES=first bash scripts/train_v4.sh
#   RUN=cv-abl-ground MODEL="bev_free_space=true bev_ground_relative=true" bash scripts/train_v4.sh
# and the default generator's worlds mixed back in (for synth-val):
#   RUN=cv-abl-mixsynth EXTRA="cache/synth-train" STAGES=first bash scripts/train_v4.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/train_v4.sh
source scripts/real_mix.sh
RUN=runs/cv-v4-kitti
$B/python scripts/rescore_sampler.py "$RUN" --voxel-m 0.1 --summary "$RUN/summary_voxel_0.1.json"
real_mix_export "$RUN" 5 "$RUN/summary_voxel_0.1.json" "PoinTr-style terrain extension v5: v4's network and weights (v2 fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs and real future-frame targets of sequences 00-07; docs/model.md) served with voxel thinning (0.1 m) before farthest point sampling (8 % faster preprocessing); threshold THRESHOLD chosen on those sequences; cross-validation rescored with the thinning (docs/performance.md)." \
  --preprocess voxel_m=0.1
