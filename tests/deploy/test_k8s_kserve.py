"""deploy/kubernetes/kserve/: the ServingRuntime and InferenceService against KServe's own field tables.

KServe's CRDs are not on PyPI and this machine reaches nothing else, so they are not vendored. The `kserve`
wheel (PyPI) carries the OpenAPI-generated models of the same API; tests/deploy/kserve_fields.json is their
field tables (deploy/kubernetes/kserve/fields_from_wheel.py). Walking a manifest along them catches an
unknown field or a wrong type; where a field is a Kubernetes type (V1Container, V1Probe, ...) that part is
validated against kubernetes-validate's schema of that type. KServe's own value rules (enums, CEL) are
not in the tables and not checked.
"""

from __future__ import annotations

import copy
import json
import re
from functools import cache
from pathlib import Path
from typing import Any

import pytest
from k8s_testlib import K8S, K8S_VERSION, find

jsonschema = pytest.importorskip("jsonschema", reason="pip install kubernetes-validate (dev extra)")
pytest.importorskip("kubernetes_validate", reason="pip install kubernetes-validate (dev extra)")
import referencing  # noqa: E402  (a dependency of jsonschema)

FIELDS = json.loads((Path(__file__).with_name("kserve_fields.json")).read_text())
CLASSES: dict[str, dict[str, str]] = FIELDS["classes"]
ROOT_CLASS = {"InferenceService": "V1beta1InferenceService", "ServingRuntime": "V1alpha1ServingRuntime"}
PRIMITIVES = {"str": str, "int": int, "bool": bool, "float": (int, float), "object": object}
UNCHECKED = {"ResourceQuantity", "V1beta1MetricQuantity"}  # int-or-string quantities


@cache
def _k8s_schema_dir() -> Path:
    import kubernetes_validate

    return Path(kubernetes_validate.__file__).parent / "kubernetes-json-schema" / f"v{K8S_VERSION}-local-strict"


@cache
def _k8s_validator(type_name: str) -> Any | None:
    """A validator for Kubernetes type V1<Name> (strict schema of `<name>-v1.json`), or None if unknown."""
    m = re.fullmatch(r"V1([A-Z]\w+)", type_name)
    if not m:
        return None
    for stem in (f"{m[1].lower()}-v1", f"{m[1].lower()}-meta-v1"):
        path = _k8s_schema_dir() / f"{stem}.json"
        if path.exists():
            schema = json.loads(path.read_text())
            defs = json.loads((_k8s_schema_dir() / "_definitions.json").read_text())
            registry = referencing.Resource.from_contents(defs) @ referencing.Registry()
            return jsonschema.Draft202012Validator(schema, registry=registry)
    return None


def walk(value: Any, typ: str, where: str) -> list[str]:
    """Problems of `value` read as openapi type `typ` (kserve table, Kubernetes schema or primitive)."""
    if m := re.fullmatch(r"list\[(.+)\]", typ):
        if not isinstance(value, list):
            return [f"{where}: expected a list ({typ})"]
        return [p for i, v in enumerate(value) for p in walk(v, m[1], f"{where}[{i}]")]
    if m := re.fullmatch(r"dict\(str, (.+)\)", typ):
        if not isinstance(value, dict):
            return [f"{where}: expected a map ({typ})"]
        return [p for k, v in value.items() for p in walk(v, m[1], f"{where}.{k}")]
    if typ in PRIMITIVES:
        ok = isinstance(value, PRIMITIVES[typ]) and not (typ in ("int", "float") and isinstance(value, bool))
        return [] if ok else [f"{where}: expected {typ}, got {type(value).__name__} {value!r}"]
    if typ in CLASSES:
        if not isinstance(value, dict):
            return [f"{where}: expected an object ({typ})"]
        fields = CLASSES[typ]
        problems = [
            f"{where}.{k}: no such field in {typ} (kserve {FIELDS['kserve_version']})" for k in value if k not in fields
        ]
        return problems + [p for k, v in value.items() if k in fields for p in walk(v, fields[k], f"{where}.{k}")]
    if typ in UNCHECKED:
        return []
    validator = _k8s_validator(typ)
    if validator is None:
        return [f"{where}: type {typ} is neither in the kserve tables nor a known Kubernetes type"]
    return [f"{where}: {e.message} (Kubernetes {typ})" for e in validator.iter_errors(value)]


def _kserve_objects() -> list[Any]:
    return [
        pytest.param(find(kind, name), id=kind)
        for kind, name in (("ServingRuntime", "terrain-extension"), ("InferenceService", "pointr-terrain"))
    ]


@pytest.mark.parametrize("obj", _kserve_objects())
def test_kserve_object_matches_kserve_field_tables(obj: dict[str, Any]) -> None:
    assert walk(obj, ROOT_CLASS[obj["kind"]], obj["kind"]) == []


@pytest.mark.parametrize(
    ("path", "bad", "expect"),
    [
        (("spec", "predictor", "model"), ("protocolVersoin", "v2"), "no such field"),
        (("spec", "predictor"), ("minReplicas", "three"), "expected int"),
        (("spec", "predictor", "securityContext"), ("runAsUser", "root"), "Kubernetes V1PodSecurityContext"),
    ],
)
def test_walker_finds_typos_and_wrong_types(path: tuple[str, ...], bad: tuple[str, Any], expect: str) -> None:
    isvc = copy.deepcopy(find("InferenceService", "pointr-terrain"))
    node = isvc
    for key in path:
        node = node[key]
    node[bad[0]] = bad[1]
    problems = walk(isvc, ROOT_CLASS["InferenceService"], "InferenceService")
    assert len(problems) == 1 and expect in problems[0], problems


def test_inference_service_uses_the_runtime_with_protocol_v2() -> None:
    rt, isvc = find("ServingRuntime", "terrain-extension"), find("InferenceService", "pointr-terrain")
    model = isvc["spec"]["predictor"]["model"]
    assert model["runtime"] == rt["metadata"]["name"] and model["protocolVersion"] == "v2"
    assert "v2" in rt["spec"]["protocolVersions"]
    assert model["modelFormat"]["name"] in {f["name"] for f in rt["spec"]["supportedModelFormats"]}
    # KServe serves /v2/models/<isvc name>/...; the service names a model after its folder in the store
    assert (K8S.parents[1] / "model_store" / isvc["metadata"]["name"]).is_dir()
    assert model["storageUri"] == f"pvc://{find('PersistentVolumeClaim', 'terrain-model-store')['metadata']['name']}"
    # the same scaling signal and target as the plain HPA (in-flight requests per pod)
    hpa_target = float(
        find("HorizontalPodAutoscaler", "terrain")["spec"]["metrics"][0]["pods"]["target"]["averageValue"]
    )
    assert isvc["spec"]["predictor"]["scaleMetric"] == "concurrency"
    assert isvc["spec"]["predictor"]["scaleTarget"] == hpa_target
