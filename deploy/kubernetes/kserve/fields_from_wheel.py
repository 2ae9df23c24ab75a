"""Write the field tables of KServe's InferenceService and ServingRuntime from the `kserve` wheel on PyPI.

KServe publishes its CRDs in its repository, not on PyPI; the wheel carries the OpenAPI-generated models
(`kserve/models/*.py`: `openapi_types` and `attribute_map` per class). This reads them without importing
kserve (its dependencies are heavy) and keeps the classes reachable from the two roots, as
{class: {json field: openapi type}}. tests/deploy/test_k8s_kserve.py walks the manifests against it: an
unknown field or a wrong type fails; fields of Kubernetes types (V1Container, ...) are checked against
kubernetes-validate's schemas.

    pip download kserve==0.21.0 --no-deps -d /tmp/kserve
    python deploy/kubernetes/kserve/fields_from_wheel.py /tmp/kserve/kserve-0.21.0-py3-none-any.whl
"""

from __future__ import annotations

import ast
import json
import re
import sys
import zipfile
from pathlib import Path

ROOTS = ("V1beta1InferenceService", "V1alpha1ServingRuntime")
OUT = Path(__file__).resolve().parents[3] / "tests" / "deploy" / "kserve_fields.json"


def class_tables(wheel: Path) -> dict[str, dict[str, str]]:
    """{class name: {json field: openapi type}} of every model class in the wheel."""
    tables: dict[str, dict[str, str]] = {}
    with zipfile.ZipFile(wheel) as z:
        for name in z.namelist():
            if not re.fullmatch(r"kserve/models/v\w+\.py", name):
                continue
            for node in ast.walk(ast.parse(z.read(name))):
                if not isinstance(node, ast.ClassDef):
                    continue
                assigns = {
                    t.id: ast.literal_eval(s.value)
                    for s in node.body
                    if isinstance(s, ast.Assign)
                    for t in s.targets
                    if isinstance(t, ast.Name) and t.id in ("openapi_types", "attribute_map")
                }
                if "openapi_types" in assigns:
                    types, names = assigns["openapi_types"], assigns["attribute_map"]
                    tables[node.name] = {names[k]: v for k, v in types.items()}
    return tables


def reachable(tables: dict[str, dict[str, str]], roots: tuple[str, ...]) -> dict[str, dict[str, str]]:
    keep: dict[str, dict[str, str]] = {}
    todo = list(roots)
    while todo:
        cls = todo.pop()
        if cls in keep or cls not in tables:
            continue  # Kubernetes' own types (V1Container, ...) live in the kubernetes package, not here
        keep[cls] = tables[cls]
        todo += [t for typ in tables[cls].values() for t in re.findall(r"\b(V1\w+|K8s\w+)\b", typ)]
    return dict(sorted(keep.items()))


def main(argv: list[str]) -> int:
    if len(argv) != 1 or not argv[0].endswith(".whl"):
        print("usage: fields_from_wheel.py kserve-<version>-py3-none-any.whl", file=sys.stderr)
        return 2
    wheel = Path(argv[0])
    version = wheel.name.split("-")[1]
    doc = {"kserve_version": version, "source": f"{wheel.name}: kserve/models/*.py", "classes": {}}
    doc["classes"] = reachable(class_tables(wheel), ROOTS)
    OUT.write_text(json.dumps(doc, indent=1, sort_keys=False) + "\n")
    print(f"{OUT}: {len(doc['classes'])} classes of kserve {version}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
