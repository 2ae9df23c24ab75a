"""Readers shared by the deploy tests: the Kubernetes manifests, compose.yaml and the Dockerfile."""

from __future__ import annotations

import re
import shlex
from functools import cache
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[2]
K8S = REPO / "deploy" / "kubernetes"
K8S_VERSION = "1.30.0"  # the oldest Kubernetes still in most providers' support windows
NOT_MANIFESTS = {K8S / "prometheus-adapter" / "values.yaml"}  # Helm values for the adapter, not an object


def load_yaml_docs(path: Path) -> list[dict[str, Any]]:
    return [d for d in yaml.safe_load_all(path.read_text()) if d is not None]


def manifest_files() -> list[Path]:
    """Every Kubernetes object file under deploy/kubernetes/ (kustomizations and Helm values excluded)."""
    return sorted(p for p in K8S.rglob("*.yaml") if p.name != "kustomization.yaml" and p not in NOT_MANIFESTS)


@cache
def all_objects() -> list[tuple[Path, dict[str, Any]]]:
    """Parsed once per session: treat as read-only (copy.deepcopy before changing one)."""
    return [(p, d) for p in manifest_files() for d in load_yaml_docs(p)]


def find(kind: str, name: str) -> dict[str, Any]:
    hits = [d for _, d in all_objects() if d["kind"] == kind and d["metadata"]["name"] == name]
    assert len(hits) == 1, f"expected one {kind}/{name} under deploy/kubernetes/, found {len(hits)}"
    return hits[0]


def container(obj: dict[str, Any], name: str | None = None) -> dict[str, Any]:
    """The (named, or only) container of a Deployment or ServingRuntime."""
    spec = obj["spec"]["template"]["spec"] if obj["kind"] == "Deployment" else obj["spec"]
    cs = [c for c in spec["containers"] if name is None or c["name"] == name]
    assert len(cs) == 1, f"{obj['kind']}/{obj['metadata']['name']}: expected one container {name or ''}"
    return cs[0]


def env_of(c: dict[str, Any]) -> dict[str, str]:
    env = {}
    for e in c.get("env", []):
        assert "value" in e, f"container {c['name']}: env {e['name']} must be a plain value (valueFrom is not checked)"
        assert isinstance(e["value"], str), f"container {c['name']}: env {e['name']} must be a string in YAML"
        env[e["name"]] = e["value"]
    return env


def compose() -> dict[str, Any]:
    return yaml.safe_load((REPO / "compose.yaml").read_text())


def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined, comments dropped."""
    logical, current = [], ""
    for line in (REPO / "Dockerfile").read_text().splitlines():
        if not current and (not line.strip() or line.lstrip().startswith("#")):
            continue
        if line.rstrip().endswith("\\"):
            current += line.rstrip()[:-1] + " "
            continue
        logical.append(current + line)
        current = ""
    return [(ln.split(None, 1)[0].upper(), ln.split(None, 1)[1] if " " in ln.strip() else "") for ln in logical]


def dockerfile_env() -> dict[str, str]:
    env: dict[str, str] = {}
    for instr, args in dockerfile_instructions():
        if instr == "ENV":
            for token in shlex.split(args):
                key, _, value = token.partition("=")
                env[key] = value
    return env


def dockerfile_user() -> str:
    users = [args.strip() for instr, args in dockerfile_instructions() if instr == "USER"]
    assert users, "the Dockerfile sets no USER"
    return users[-1]


def dockerfile_healthcheck() -> dict[str, Any]:
    """The HEALTHCHECK's options in seconds / counts and the URL path it fetches."""
    [args] = [a for i, a in dockerfile_instructions() if i == "HEALTHCHECK"]
    opts = dict(re.findall(r"--([a-z-]+)=(\S+)", args))
    paths = re.findall(r"(/v2/health/\w+)", args)
    assert len(paths) == 1, f"HEALTHCHECK should fetch one /v2/health/* path, got {paths}"
    seconds = {k: float(v.rstrip("s")) for k, v in opts.items() if v.endswith("s")}
    return {**seconds, "retries": int(opts["retries"]), "path": paths[0]}


def duration_s(text: str) -> float:
    """A compose duration such as '40s' or '1m30s' in seconds."""
    parts = re.fullmatch(r"(?:(\d+)m)?(?:(\d+(?:\.\d+)?)s)?", text)
    assert parts and text, f"not a compose duration: {text!r}"
    return 60 * float(parts[1] or 0) + float(parts[2] or 0)
