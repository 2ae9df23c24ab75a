"""checkov's Kubernetes policies over deploy/kubernetes/: every failed check is explained in docs/deploy.md.

Open-source checkov reports no severities (they need a Prisma Cloud key), so no failure is let through as
"low": each failed check id must have a row in docs/deploy.md's "checkov" table, and each row must still be
a failure (no stale explanations). checkov pins packages the project's venv cannot take (packaging<24), so it
runs from its own install: $CHECKOV or `checkov` on PATH (docs/deploy.md, "Validation").
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess

import pytest
from k8s_testlib import K8S, REPO

CHECKOV = os.environ.get("CHECKOV") or shutil.which("checkov")


def explained_checks() -> set[str]:
    text = (REPO / "docs" / "deploy.md").read_text()
    section = text.split("### checkov", 1)[1].split("\n## ", 1)[0]
    return set(re.findall(r"^\| `(CKV2?_K8S_\d+)` \|", section, flags=re.M))


@pytest.mark.skipif(CHECKOV is None, reason="checkov not installed: set CHECKOV=/path/to/checkov (docs/deploy.md)")
def test_every_checkov_failure_is_explained() -> None:
    run = subprocess.run(
        [CHECKOV, "-d", str(K8S), "--framework", "kubernetes", "-o", "json", "--quiet", "--skip-download"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "BC_SKIP_MAPPING": "TRUE"},
    )
    assert run.returncode in (0, 1), f"checkov failed to run ({run.returncode}): {run.stderr[-2000:]}"
    reports = json.loads(run.stdout)
    reports = reports if isinstance(reports, list) else [reports]
    assert sum(r["summary"]["resource_count"] for r in reports) >= 10, "checkov saw too few objects"
    assert sum(r["summary"]["passed"] for r in reports) > 0
    failed = {f["check_id"] for r in reports for f in r["results"]["failed_checks"]}
    explained = explained_checks()
    assert failed - explained == set(), f"failed checks not explained in docs/deploy.md: {sorted(failed - explained)}"
    assert explained - failed == set(), f"docs/deploy.md explains checks that pass now: {sorted(explained - failed)}"
