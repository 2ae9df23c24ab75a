# The real-mix recipe that scripts/train_v3.sh and scripts/train_v4.sh share: the data both train on, the
# cross-validation over real sequences and the export. Sourced by them after `set -euo pipefail` and a
# `cd` to the repository. Every step skips what is already on disk (generated sequences, cache samples,
# training checkpoints, finished folds), so a rerun resumes.
B=.venv/bin
[ -x "$B/terrain-model" ] || bash scripts/dev.sh setup
MINI=../shared/data/semantic-kitti-mini
LONG=../shared/data/semantic-kitti-long

# real_mix_data NAME [terrain-data synth options]: the synthetic training worlds data/NAME and their
# targets cache/NAME; the default worlds' held-out set (synth-val, which v2-v5 are all scored on); the
# plain real targets and the real pairs (docs/data.md)
real_mix_data() {
  local name=$1
  shift
  $B/terrain-data synth --out "data/$name" --sequences 64 --frames 6 --seed 0 "$@"
  $B/terrain-data synth --out data/synth-val --sequences 12 --frames 4 --seed 1000
  $B/terrain-data targets --root "data/$name" --out "cache/$name"
  $B/terrain-data targets --root data/synth-val --out cache/synth-val
  $B/terrain-data targets --root "$MINI" --out cache/real
  $B/terrain-data targets --root "$LONG" --out cache/real-long
  $B/terrain-data real-pairs --root "$MINI" --out cache/real-pairs --variants 6
  $B/terrain-data real-pairs --root "$LONG" --out cache/real-long-pairs --variants 4
  mkdir -p runs
}

# real_mix_cv TRAIN_CACHE OUT [crossval options]: v2 fine-tuned 600 steps x 8 on TRAIN_CACHE + the real
# pairs and targets, on 4 folds of 2 real sequences, then on all 8 (OUT/final); one torch thread per run
# (two shared cores: single-thread processes degrade gracefully beside others, 2-thread OpenMP does not).
# FOLDS (default the 4 outer folds) replaces the folds: the inner folds of scripts/train_v9.sh, which name
# only an outer fold's 6 training sequences, so that its 2 test sequences reach no cache.
real_mix_cv() {
  local train=$1 out=$2
  shift 2
  $B/terrain-model crossval --folds "${FOLDS:-00,01/02,03/04,05/06,07}" \
    --train-cache "$train" \
    --extra-train-cache cache/real-pairs --extra-train-cache cache/real-long-pairs \
    --extra-train-cache cache/real:repeat=2 --extra-train-cache cache/real-long \
    --eval-cache cache/real --val-cache cache/synth-val \
    --init-from model_store/pointr-terrain/2 --steps 600 --batch-size 8 --lr 3e-4 \
    --out "$out" --final --threads 1 "$@"
}

# real_mix_export OUT VERSION METRICS DESCRIPTION [export options]: OUT/final exported as
# model_store/pointr-terrain/VERSION (unless that exists) with the threshold the final run chose on its
# training sequences and METRICS (a JSON file) in its manifest; THRESHOLD in DESCRIPTION becomes that value
real_mix_export() {
  local out=$1 version=$2 metrics=$3 description=$4 thr
  shift 4
  thr=$($B/python -c "import json; print(json.load(open('$out/crossval.json'))['runs']['final']['threshold'])")
  if [ ! -d "model_store/pointr-terrain/$version" ]; then
    $B/terrain-model export --checkpoint "$out/final/ckpt_last.pt" --store model_store --version "$version" \
      --confidence-threshold "$thr" --metrics "$metrics" --description "${description//THRESHOLD/$thr}" "$@"
  fi
}

VETO_CURVES=fusion_sweep_veto.json  # in RUN: every fold model's curves on v12's grid
VETO_SWEEP=(--gaps 0,0.4,0.8,1.2,1.6 --thresholds 0.05:0.3:0.01 --baseline directions=none --veto seen-nonroad
  --sweep-out "$VETO_CURVES")  # v12's grid
VETO_EXPORT=(--store model_store --fusion-baseline directions=none --fusion-veto seen-nonroad
  --preprocess voxel_m=0.2 --preprocess bucket_height=5)  # the served sampler, v11's baseline, v12's veto

# fused_choice SUMMARY: "THRESHOLD GAP" of a fusion_nested.py summary
fused_choice() {
  $B/python -c "import json; s = json.load(open('$1')); print(s['final_threshold'], s['final_gap_m'])"
}

# fused_nested_export RUN VERSION DESCRIPTION: v12's nested choice of fusion gap and threshold (the veto, v11's
# cheaper baseline, v12's grid; scripts/fusion_nested.py, ~8 min) over RUN's outer and inner folds, written to
# RUN/summary_fusion_veto.json unless it exists, then RUN/final exported with it as model_store/pointr-terrain/
# VERSION (unless that exists; the served sampler: 0.2 m voxels, bucket FPS h = 5). THRESHOLD and GAP in
# DESCRIPTION become the chosen values.
fused_nested_export() {
  local run=$1 version=$2 description=$3 summary=$1/summary_fusion_veto.json thr gap
  [ -f "$summary" ] || OMP_NUM_THREADS=2 $B/python scripts/fusion_nested.py "$run" "${VETO_SWEEP[@]}" --summary "$summary"
  read -r thr gap <<< "$(fused_choice "$summary")"
  description=${description//THRESHOLD/$thr}
  [ -d "model_store/pointr-terrain/$version" ] || $B/terrain-model export --checkpoint "$run/final/ckpt_last.pt" \
    --version "$version" --confidence-threshold "$thr" --fusion-gap-m "$gap" --metrics "$summary" "${VETO_EXPORT[@]}" \
    --description "${description//GAP/$gap}"
}

# precision_export RUN VERSION NETWORK_FROM DESCRIPTION: the precision rule's nested choice of gap and threshold
# (fusion_nested.py --rule precision: the most precise setting whose worst margin keeps 5 %) from RUN's curves
# (v12's grid; computed first, ~8 min, where RUN has none), written to RUN/summary_fusion_precision.json unless it
# exists; then the network of the store version NETWORK_FROM, bit for bit, exported with it as VERSION (unless that
# exists). THRESHOLD and GAP in DESCRIPTION become the chosen values.
precision_export() {
  local run=$1 version=$2 from=$3 description=$4 summary=$1/summary_fusion_precision.json thr gap
  [ -f "$run/$VETO_CURVES" ] || OMP_NUM_THREADS=2 $B/python scripts/fusion_nested.py "$run" "${VETO_SWEEP[@]}"
  [ -f "$summary" ] || $B/python scripts/fusion_nested.py "$run" --from-sweep "$VETO_CURVES" \
    --rule precision --summary "$summary"
  read -r thr gap <<< "$(fused_choice "$summary")"
  description=${description//THRESHOLD/$thr}
  [ -d "model_store/pointr-terrain/$version" ] || $B/terrain-model export --network-from "$from" \
    --version "$version" --confidence-threshold "$thr" --fusion-gap-m "$gap" --metrics "$summary" "${VETO_EXPORT[@]}" \
    --description "${description//GAP/$gap}"
}
