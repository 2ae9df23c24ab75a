#!/usr/bin/env bash
# Reproduce pointr-terrain/12: v11 (scripts/train_v11.sh, resumable) with a veto in its fusion: no point of the answer,
# the network's or the baseline's, on a pixel where the scan itself sees something that is not road (a return off the
# baseline's road region, or one above its ground band); a vetoed network point confirms nothing. The gap and threshold
# are chosen again by the same nested cross-validation (docs/model.md, v12). No training.
#   bash scripts/train_v12.sh       # ~10 min here once v9's runs exist
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh  # B, fused_nested_export
# v9's fold models (runs/, not in git): train_v9.sh trains what is missing (and train_v8.sh before it)
[ -f runs/cv-v6-k8/inner3/fold2/ckpt_last.pt ] && [ -f runs/cv-v6-k8/final/ckpt_last.pt ] || bash scripts/train_v9.sh
RUN=runs/cv-v6-k8
fused_nested_export "$RUN" 12 "PoinTr-style terrain extension v12: v9's network, weights and sampler (v6's recipe: v2 \
fine-tuned 600 steps x 8 on KITTI-like synthetic worlds + real SemanticKITTI pairs and future-frame targets of \
sequences 00-07, 8 neighbours per edge convolution; one point per 0.2 m voxel, then bucket FPS with kd-tree height \
5). Its answer: the points with confidence >= THRESHOLD, plus the points of the label-free geometric baseline without \
its ray extension (the closed visible road) within GAP m (bird's-eye view) of one of them, and none of either on a \
pixel where the scan itself sees something that is not road (a return off the baseline's road region, or one above \
its ground band: a car, a hedge, a curb's top). The gap and threshold were chosen together by nested \
cross-validation against the full baseline (docs/model.md, v12)."
