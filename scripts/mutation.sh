#!/usr/bin/env bash
# Mutation testing of the modules that decide correctness (which ones, and the fast tests mapped to each:
# pyproject.toml [tool.mutmut]; how to read the result: docs/testing.md).
#   bash scripts/mutation.sh                      # the default scope below (a few minutes on 2 cores)
#   bash scripts/mutation.sh 'terrain.model.loss.*'   # only the mutants whose names match
#   MUTATION_JOBS=1 bash scripts/mutation.sh      # fewer parallel children (default: 2)
# Runs in a scratch copy of the working tree (.mutation/, gitignored), so the checkout is never modified;
# a rerun regenerates only changed files, but tests every mutant its patterns match again. Writes
# .mutation/results.txt (every mutant and its status) and .mutation/summary.md (per module, and the
# survivors' diffs); docs/results/mutation.md is the committed copy of the last full run's summary.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PY=${PYTHON:-$ROOT/.venv/bin/python}
WORK=$ROOT/.mutation/src
# The functions mutated: whole modules, except where only the limit and threshold code is in scope
# (of service/http/body.py the body limit and the upload rules, the rest is exercised by the slower HTTP
# tests; of service/pipeline.py `format_rows`; of the manifest, the parsing and validation that carry the
# confidence threshold). mutmut skips functions under a decorator other than @classmethod/@staticmethod
# (`UploadGate.enter`, `_body_read_errors`, `Admission.enter`: context managers, tested all the same).
DEFAULT=(
  'terrain.model.loss.*' 'terrain.model.metrics.*' 'terrain.data.targets.*'
  'terrain_spec.grid.*' 'terrain_spec.preprocess.*'
  'terrain_spec.manifest.xǁModelManifestǁfrom_dict__*' 'terrain_spec.manifest.xǁModelManifestǁvalidate__*'
  'service.batcher.*'
  'service.http.body.x_read_body__*' 'service.http.body.x__read_exact__*'
  'service.http.body.xǁUploadPolicyǁ*' 'service.http.body.xǁUploadGateǁ*' 'service.admission.*'
  'service.pipeline.x_format_rows__*'
  'terrain_spec.fusion.*'
)
[ $# -gt 0 ] || set -- "${DEFAULT[@]}"  # the summary always counts the default scope

# Refresh the copy: the working tree's files (tracked and new, not ignored) with their mtimes, which
# mutmut compares to decide what to mutate again; its own mutants/ folder stays.
mkdir -p "$WORK"
find "$WORK" -mindepth 1 -maxdepth 1 ! -name mutants -exec rm -rf {} +
git ls-files -z -co --exclude-standard | tar --null -T - -cf - | tar -xpf - -C "$WORK"
# the tests find the real scans at <repo>/../shared/data; in mutants/ that is $WORK/shared
[ -e "$ROOT/../shared" ] && ln -sfn "$(cd "$ROOT/.." && pwd)/shared" "$WORK/shared"

cd "$WORK"
export PYTHONPATH="$WORK/mutants/clients"  # mutmut puts mutants/ first on sys.path itself
"$PY" -m mutmut run --max-children "${MUTATION_JOBS:-2}" "$@"
"$PY" -m mutmut results --all true > "$ROOT/.mutation/results.txt"
"$PY" "$ROOT/scripts/mutation_summary.py" "$ROOT/.mutation/results.txt" "$WORK" "${DEFAULT[@]}" \
  > "$ROOT/.mutation/summary.md"
head -n 20 "$ROOT/.mutation/summary.md"
echo "every mutant: .mutation/results.txt; per module and the survivors' diffs: .mutation/summary.md"
