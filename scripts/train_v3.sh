#!/usr/bin/env bash
# Reproduce pointr-terrain/3 from nothing but ../shared/data and the shipped v2: data, real pairs, the
# 4-fold cross-validation over real sequences, the final run on all of them, the export.
#   bash scripts/train_v3.sh            # resumable: rerun after an interruption and it continues
# The recipe's steps are scripts/real_mix.sh. Two folds train at a time with one torch thread each.
# The whole run took about 50 min of this 2-core machine (docs/model.md gives the breakdown).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/real_mix.sh

# 1. data: the default synthetic worlds and their targets, the real targets, the real pairs
real_mix_data synth-train

# 2. the recipe, on 4 folds of 2 real sequences and then on all 8 (runs/cv-v3/final)
cv() { real_mix_cv cache/synth-train runs/cv-v3 "$@"; }
cv --only 0 > runs/cv-v3-fold0.log 2>&1 & cv --only 1 > runs/cv-v3-fold1.log 2>&1 & wait
cv --only 2 > runs/cv-v3-fold2.log 2>&1 & cv --only 3 > runs/cv-v3-fold3.log 2>&1 & wait
cv --only final --threads 2
cv   # every fold finished: rewrites runs/cv-v3/crossval.md

# 3. export with the threshold the final run chose on its training sequences
real_mix_export runs/cv-v3 3 runs/cv-v3/summary.json "PoinTr-style terrain extension v3: v2 fine-tuned 600 steps x 8 on synthetic + real SemanticKITTI pairs (virtual occluders, range truncation, branch removal) and real future-frame targets of sequences 00-07; threshold THRESHOLD chosen on those sequences; cross-validated on whole held-out sequences (docs/model.md)."
