#!/usr/bin/env bash
# An ablation, not shipped (2026-12-15, sixth session): v6/v8's recipe (v2 fine-tuned 600 steps x 8 on KITTI-like
# synthetic worlds + real SemanticKITTI pairs and future-frame targets of sequences 00-07, 8 neighbours per
# edge convolution) with twice the real pairs: 6 more virtual-occluder / truncation / side-road pairs per
# mini frame, drawn with another seed (cache/real-pairs-seed1). Cross-validated on the same 4 folds of whole
# held-out sequences, then scored as served (0.2 m voxels, bucket FPS h = 5). docs/model.md, "Twice the real
# pairs". Its shipping rule was fixed before the folds were scored: all 8 means over the baseline with each
# fold at the threshold it chose on its training sequences. It beat 7 (strict cd_pt lost), so it exports nothing.
#   bash scripts/ablate_pairs2x.sh       # resumable: every step skips what is on disk (~30 min here)
# The first look ran fold 2 alone (`--only 2`, 2 threads, 7.5 min); the rest two at a time, 1 thread each.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh
RUN=runs/cv-pairs2x
real_mix_data synth-kitti-train --profile kitti  # the v4-v9 caches (each step skips what exists)
$B/terrain-data real-pairs --root "$MINI" --out cache/real-pairs-seed1 --variants 6 --seed 1
cv() {  # cv FOLD: one run of the cross-validation (a fold number or final), resumable
  $B/terrain-model crossval --folds "00,01/02,03/04,05/06,07" \
    --train-cache cache/synth-kitti-train \
    --extra-train-cache cache/real-pairs --extra-train-cache cache/real-pairs-seed1 \
    --extra-train-cache cache/real-long-pairs \
    --extra-train-cache cache/real:repeat=2 --extra-train-cache cache/real-long \
    --eval-cache cache/real --val-cache cache/synth-val \
    --init-from model_store/pointr-terrain/2 --steps 600 --batch-size 8 --lr 3e-4 \
    --out "$RUN" --threads 1 --model k_group=8 --figures 0 --final --only "$1" > "$RUN-$1.log" 2>&1
}
mkdir -p "$RUN"
cv 0 & a=$!; cv 1 & b=$!; wait $a; wait $b
cv 2 & a=$!; cv 3 & b=$!; wait $a; wait $b
cv final
# every fold at every threshold as served, and at the threshold it chose on its training sequences
OMP_NUM_THREADS=2 $B/python scripts/heldout_sweep.py "$RUN" --voxel-m 0.2 --bucket-height 5 \
  --thresholds 0.05:0.3:0.01 --out "$RUN/heldout_sweep_fine.json"
