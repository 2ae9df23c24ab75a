#!/usr/bin/env bash
# What the fusion with the baseline costs the service: v9 (the network alone) against v10 (v9's network fused
# with the geometric baseline, terrain_spec/fusion.py) and v11 (fused with the baseline without its rays),
# each served alone from a copy of its version folder,
# in interleaved rounds (9 10 9 10 ...), with bench/bench_service.py --quick: 1-client latency in process, over
# HTTP and Zenoh with the server's split, and HTTP throughput at 1 and 4 clients (batch 4, the default).
# Variant "10p" is v10 with TERRAIN_PREPROCESS_PROCESSES=true (preprocessing and the baseline in worker
# processes, off the GIL). CPU-heavy: run it alone (flock /tmp/work/cpu.lock bash bench/fusion_ab.sh).
# ~1.5 min per run.
#   ROUNDS=2 VARIANTS="9 10 11 10p" OUT=bench/results/fusion_ab/run2 bash bench/fusion_ab.sh
#   -> OUT/v{9,10,11,10p}_r{1,2}.json and OUT/summary.json (run1: v9, v10, 10p; run2: v9, v10, v11; run4: v11, v12)
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS=${ROUNDS:-2}
VARIANTS=${VARIANTS:-9 10 11}
OUT=${OUT:-bench/results/fusion_ab}
mkdir -p "$OUT"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for v in $(printf '%s\n' $VARIANTS | sed 's/p$//' | sort -u); do  # each version served alone
  mkdir -p "$tmp/v$v/pointr-terrain"
  cp -r "model_store/pointr-terrain/$v" "$tmp/v$v/pointr-terrain/"
done
for r in $(seq 1 "$ROUNDS"); do
  for variant in $VARIANTS; do
    procs=false; [ "${variant%p}" != "$variant" ] && procs=true
    TERRAIN_PREPROCESS_PROCESSES=$procs .venv/bin/python bench/bench_service.py --store "$tmp/v${variant%p}" \
      --quick --clients 1,4 --batch-sizes 4 --throughput-transports http --stream-rates "" \
      --out "$OUT/v${variant}_r$r.json"
  done
done
OUT=$OUT .venv/bin/python - <<'PY'
import glob, json, os, statistics
out = os.environ["OUT"]
rows = {}
for path in sorted(glob.glob(f"{out}/v*_r*.json")):
    d = json.load(open(path)); v = path.split("/")[-1].split("_r")[0]
    t = {r["clients"]: r for r in d["throughput"]}
    rows.setdefault(v, []).append((d["latency_one_client"]["http"]["p50_ms"], d["latency_one_client"]["http"]["p99_ms"],
                                   t[1]["scans_per_s"], t[4]["scans_per_s"], t[4]["p99_ms"]))
summary = {str(v): dict(zip(("http_p50_ms", "http_p99_ms", "scans_per_s_1", "scans_per_s_4", "p99_ms_4"),
                            (statistics.median(c) for c in zip(*r)))) | {"runs": len(r)} for v, r in rows.items()}
json.dump(summary, open(f"{out}/summary.json", "w"), indent=1)
for v, s in summary.items():
    print(f"{v}: " + "  ".join(f"{k} {x:.1f}" for k, x in s.items() if k != "runs") + f"  ({s['runs']} runs)")
PY
