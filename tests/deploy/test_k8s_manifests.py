"""deploy/kubernetes/: valid Kubernetes objects, in agreement with compose.yaml, the Dockerfile, the service's
Settings and metrics, and sized from the project's measurements (bench/results/*.json)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import pytest
import yaml
from k8s_testlib import (
    K8S,
    K8S_VERSION,
    REPO,
    all_objects,
    compose,
    container,
    dockerfile_env,
    dockerfile_healthcheck,
    dockerfile_user,
    duration_s,
    env_of,
    find,
    load_yaml_docs,
)
from pydantic import TypeAdapter

kubernetes_validate = pytest.importorskip("kubernetes_validate", reason="pip install kubernetes-validate (dev extra)")

CRD_KINDS = {"ServiceMonitor", "ServingRuntime", "InferenceService"}  # not in Kubernetes' own schemas
SERVICE_DEPLOYMENTS = ("terrain", "terrain-streams")
FOOTPRINT = json.loads((REPO / "bench" / "results" / "footprint.json").read_text())
SERVICE_BENCH = json.loads((REPO / "bench" / "results" / "service.json").read_text())


def _objects_of_kubernetes() -> list[Any]:
    return [
        pytest.param(d, id=f"{p.relative_to(K8S)}:{d['kind']}/{d['metadata']['name']}")
        for p, d in all_objects()
        if d["kind"] not in CRD_KINDS
    ]


@pytest.mark.parametrize("obj", _objects_of_kubernetes())
def test_object_validates_against_the_kubernetes_schema(obj: dict[str, Any]) -> None:
    # strict: an unknown field (a typo) fails as well as a wrong type or a missing required field
    kubernetes_validate.validate(obj, K8S_VERSION, strict=True)


def test_a_typo_fails_the_schema() -> None:
    dep = json.loads(json.dumps(find("Deployment", "terrain")))
    dep["spec"]["template"]["spec"]["containers"][0]["readinesProbe"] = {}  # sic
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(dep, K8S_VERSION, strict=True)


@pytest.mark.parametrize("root", [K8S, K8S / "kserve"], ids=["base", "kserve"])
def test_kustomization_lists_exactly_the_manifests_beside_it(root: Path) -> None:
    kust = yaml.safe_load((root / "kustomization.yaml").read_text())
    listed = set(kust["resources"])
    present = {p.name for p in root.glob("*.yaml") if p.name != "kustomization.yaml"}
    assert listed == present, f"{root}: kustomization resources {sorted(listed)} != files {sorted(present)}"
    for _, obj in [(p, d) for p in root.glob("*.yaml") if p.name != "kustomization.yaml" for d in load_yaml_docs(p)]:
        if obj["kind"] != "Namespace":
            assert obj["metadata"].get("namespace") == kust["namespace"], f"{obj['kind']}/{obj['metadata']['name']}"


# --- the same service as compose.yaml and the Dockerfile ---


def effective_env(c: dict[str, Any]) -> dict[str, str]:
    """The environment the service sees in this container: the image's ENV, then the manifest's."""
    return {**dockerfile_env(), **env_of(c)}


def settings_from(env: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> Any:
    import os

    from service.config import Settings

    for key in [k for k in os.environ if k.startswith("TERRAIN_")]:
        monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    return Settings()


def _service_containers() -> list[Any]:
    return [pytest.param(find("Deployment", n), id=n) for n in SERVICE_DEPLOYMENTS] + [
        pytest.param(find("ServingRuntime", "terrain-extension"), id="kserve-runtime")
    ]


@pytest.mark.parametrize("obj", _service_containers())
def test_every_terrain_variable_is_a_valid_setting(obj: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    from service.config import Settings

    env = env_of(container(obj))
    fields = set(Settings.model_fields)
    unknown = [k for k in env if not k.startswith("TERRAIN_") or k.removeprefix("TERRAIN_").lower() not in fields]
    assert not unknown, f"not Settings fields (service/config.py): {unknown}"
    s = settings_from(effective_env(container(obj)), monkeypatch)  # raises on a bad value
    for key, value in env.items():  # and each value is taken as written, not ignored
        name = key.removeprefix("TERRAIN_").lower()
        raw = json.loads(value) if value.startswith("[") else value  # pydantic-settings: lists are JSON
        want = TypeAdapter(Settings.model_fields[name].annotation).validate_python(raw)
        assert getattr(s, name) == want, f"{key}={value!r} read as {getattr(s, name)!r}"


@pytest.mark.parametrize(("compose_name", "k8s_name"), [("terrain", "terrain"), ("streams", "terrain-streams")])
def test_compose_and_kubernetes_set_the_same_environment(compose_name: str, k8s_name: str) -> None:
    c_env = {k: str(v) for k, v in compose()["services"][compose_name]["environment"].items()}
    k_env = env_of(container(find("Deployment", k8s_name)))
    differ = {k: (v, k_env.get(k)) for k, v in c_env.items() if k_env.get(k) != v}
    assert not differ, f"compose.yaml {compose_name} vs {k8s_name} (compose, kubernetes): {differ}"


def test_only_the_stream_consumer_subscribes_and_it_is_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    subscribers = {
        n: settings_from(effective_env(container(find("Deployment", n))), monkeypatch).zenoh_stream_enabled
        for n in SERVICE_DEPLOYMENTS
    }
    assert subscribers == {"terrain": False, "terrain-streams": True}
    streams = find("Deployment", "terrain-streams")
    assert streams["spec"]["replicas"] == 1 and streams["spec"]["strategy"]["type"] == "Recreate"
    assert compose()["services"]["streams"].get("deploy", {}).get("replicas", 1) == 1
    scaled = {d["spec"]["scaleTargetRef"]["name"] for _, d in all_objects() if d["kind"] == "HorizontalPodAutoscaler"}
    assert scaled == {"terrain"}


def test_router_matches_compose_and_the_replicas_connect_to_it(monkeypatch: pytest.MonkeyPatch) -> None:
    c_router = compose()["services"]["zenoh-router"]
    router = find("Deployment", "zenoh-router")
    zenohd = container(router)
    assert zenohd["image"] == c_router["image"]
    assert zenohd["args"] == c_router["command"]
    listen_port = int(zenohd["args"][zenohd["args"].index("--listen") + 1].rsplit(":", 1)[1])
    assert [p["containerPort"] for p in zenohd["ports"]] == [listen_port]
    assert f"{listen_port}:{listen_port}" in c_router["ports"]
    svc = find("Service", "zenoh-router")
    assert [p["port"] for p in svc["spec"]["ports"]] == [listen_port]
    assert svc["spec"]["selector"] == router["spec"]["template"]["metadata"]["labels"]
    for name in SERVICE_DEPLOYMENTS:
        s = settings_from(effective_env(container(find("Deployment", name))), monkeypatch)
        assert s.zenoh_mode == "client" and s.zenoh_listen == []
        assert s.zenoh_connect == [f"tcp/{svc['metadata']['name']}:{listen_port}"]


@pytest.mark.parametrize("obj", _service_containers())
def test_ports_and_probes_agree_with_the_image(obj: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    c = container(obj)
    http_port = settings_from(effective_env(c), monkeypatch).http_port
    assert [p["containerPort"] for p in c["ports"]] == [http_port]
    named = {p.get("name"): p["containerPort"] for p in c["ports"]}
    hc = dockerfile_healthcheck()
    ready, live = c["readinessProbe"], c["livenessProbe"]
    assert ready["httpGet"]["path"] == hc["path"] == "/v2/health/ready"
    assert live["httpGet"]["path"] == "/v2/health/live"
    for probe in (ready, live, c.get("startupProbe")):
        if probe is not None:
            port = probe["httpGet"]["port"]
            assert named.get(port, port) == http_port, f"probe port {port} is not the HTTP port {http_port}"
    # the readiness probe is the HEALTHCHECK: the same period, timeout and failures before out
    assert (ready["periodSeconds"], ready["timeoutSeconds"], ready["failureThreshold"]) == (
        hc["interval"],
        hc["timeout"],
        hc["retries"],
    )


@pytest.mark.parametrize("name", SERVICE_DEPLOYMENTS)
def test_services_route_to_the_http_port(name: str) -> None:
    dep, svc = find("Deployment", name), find("Service", name)
    assert svc["spec"]["selector"] == dep["spec"]["selector"]["matchLabels"]
    assert dep["spec"]["selector"]["matchLabels"].items() <= dep["spec"]["template"]["metadata"]["labels"].items()
    names = {p["name"] for p in container(dep)["ports"]}
    assert [p["targetPort"] for p in svc["spec"]["ports"]] == ["http"] and "http" in names


@pytest.mark.parametrize("name", SERVICE_DEPLOYMENTS)
def test_shutdown_fits_in_the_grace_period(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    dep = find("Deployment", name)
    c = container(dep)
    s = settings_from(effective_env(c), monkeypatch)
    cmd = c["lifecycle"]["preStop"]["exec"]["command"]
    assert cmd[0] == "sleep" and len(cmd) == 2, f"preStop should be a plain sleep, got {cmd}"
    pre_stop_s = float(cmd[1])
    assert pre_stop_s >= 2, "the endpoints controller and kube-proxy need a few seconds to drop the pod"
    grace_s = dep["spec"]["template"]["spec"]["terminationGracePeriodSeconds"]
    # the kubelet's grace counts from preStop; then SIGTERM: drain, then accepted requests finish
    assert grace_s > pre_stop_s + s.drain_s + s.graceful_timeout_s
    compose_grace_s = duration_s(compose()["x-service"]["stop_grace_period"])
    assert compose_grace_s > s.drain_s + s.graceful_timeout_s  # the same rule, without preStop, in compose


def test_non_root_read_only_as_in_the_dockerfile() -> None:
    uid = int(dockerfile_user())
    for _, obj in all_objects():
        if obj["kind"] != "Deployment":
            continue
        pod = obj["spec"]["template"]["spec"]
        assert pod["securityContext"]["runAsNonRoot"] is True and pod["securityContext"]["runAsUser"] == uid
        assert pod["automountServiceAccountToken"] is False
        for c in pod["containers"]:
            sc = c["securityContext"]
            assert sc["readOnlyRootFilesystem"] is True and sc["allowPrivilegeEscalation"] is False
            assert sc["capabilities"]["drop"] == ["ALL"]
    for name in SERVICE_DEPLOYMENTS:
        pod = find("Deployment", name)["spec"]["template"]["spec"]
        store = dockerfile_env()["TERRAIN_MODEL_STORE"]
        [mount] = [m for m in container(find("Deployment", name))["volumeMounts"] if m["mountPath"] == store]
        assert mount["readOnly"] is True
        [vol] = [v for v in pod["volumes"] if v["name"] == mount["name"]]
        assert vol["persistentVolumeClaim"]["readOnly"] is True
        assert (
            vol["persistentVolumeClaim"]["claimName"]
            == find("PersistentVolumeClaim", "terrain-model-store")["metadata"]["name"]
        )


# --- sized from the measurements ---


def _cpu_cores(q: str) -> float:
    return float(q[:-1]) / 1000 if q.endswith("m") else float(q)


def _mib(q: str) -> float:
    units = {"Mi": 1.0, "Gi": 1024.0}
    m = re.fullmatch(r"(\d+(?:\.\d+)?)(Mi|Gi)", q)
    assert m, f"memory quantities here are written in Mi or Gi, got {q!r}"
    return float(m[1]) * units[m[2]]


@pytest.mark.parametrize("obj", _service_containers())
def test_resources_and_threads_match_the_measured_replica(obj: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    c = container(obj)
    req, lim = c["resources"]["requests"], c["resources"]["limits"]
    cores = SERVICE_BENCH["machine"]["cpus"]  # the throughput per replica was measured on this many
    assert _cpu_cores(req["cpu"]) == _cpu_cores(lim["cpu"]) == cores
    s = settings_from(effective_env(c), monkeypatch)
    assert (s.torch_threads, s.torch_threads_idle) == (cores - 1, cores), "os.cpu_count() is the node's in a pod"
    # memory: the request holds the peak under load, the limit leaves room for a second model version
    # during a hot swap (two loaded at once) and for scans waiting in the queue
    peak_mib = FOOTPRINT["memory"]["rss_peak_mb"]
    assert _mib(req["memory"]) >= 1.2 * peak_mib
    assert _mib(lim["memory"]) >= 2 * peak_mib


@pytest.mark.parametrize("name", SERVICE_DEPLOYMENTS)
def test_startup_probe_is_sized_to_the_measured_start(name: str) -> None:
    probe = container(find("Deployment", name))["startupProbe"]
    budget_s = probe.get("initialDelaySeconds", 0) + probe["periodSeconds"] * probe["failureThreshold"]
    measured_s = FOOTPRINT["startup"]["ready_s_max"]
    # 3x the slowest start measured (a busy node starts slower), but a stuck pod is restarted within minutes
    assert 3 * measured_s <= budget_s <= max(180.0, 6 * measured_s), (budget_s, measured_s)
    assert probe["periodSeconds"] <= 5, "a short period makes a pod ready soon after it can serve"


# --- autoscaling on a metric the service exports ---


def test_autoscaler_metric_is_exported_and_served_by_the_adapter_rule() -> None:
    from service.metrics import Metrics

    hpa = find("HorizontalPodAutoscaler", "terrain")
    [metric] = hpa["spec"]["metrics"]
    assert metric["type"] == "Pods"
    name = metric["pods"]["metric"]["name"]
    exported = Metrics().render().decode()
    assert f"# TYPE {name} gauge" in exported, f"{name} is not a gauge of service/metrics.py"
    rules = yaml.safe_load((K8S / "prometheus-adapter" / "values.yaml").read_text())["rules"]["custom"]
    served = [r for r in rules if r["name"]["as"] == name]
    assert len(served) == 1 and served[0]["seriesQuery"].startswith(name + "{")
    assert {"namespace", "pod"} <= set(served[0]["resources"]["overrides"])


def test_autoscaler_target_and_bounds_follow_the_benchmark() -> None:
    import sys

    sys.path.insert(0, str(REPO / "bench"))
    import capacity

    hpa = find("HorizontalPodAutoscaler", "terrain")
    target = float(hpa["spec"]["metrics"][0]["pods"]["target"]["averageValue"])
    best = SERVICE_BENCH["verdict"]["best_sustained_http"]
    # below the in-flight count of a replica's best throughput: new pods come before one saturates
    assert target < best["clients"]
    assert math.isclose(target / best["clients"], 0.75), "bench/capacity.py plans replicas at this share"
    replica = capacity.replica_from_bench(SERVICE_BENCH, best["clients"])
    assert hpa["spec"]["maxReplicas"] >= capacity.replicas_for(100, replica, 10.0, target / best["clients"])
    assert hpa["spec"]["minReplicas"] == find("Deployment", "terrain")["spec"]["replicas"]
    pdb = find("PodDisruptionBudget", "terrain")
    assert pdb["spec"]["maxUnavailable"] < hpa["spec"]["minReplicas"]
    assert pdb["spec"]["selector"]["matchLabels"] == find("Deployment", "terrain")["spec"]["selector"]["matchLabels"]


def test_service_monitor_scrapes_both_service_deployments() -> None:
    sm = find("ServiceMonitor", "terrain")
    assert sm["apiVersion"] == "monitoring.coreos.com/v1"
    sel = sm["spec"]["selector"]["matchLabels"].items()
    scraped = {
        d["metadata"]["name"]
        for _, d in all_objects()
        if d["kind"] == "Service" and sel <= d["metadata"]["labels"].items()
    }
    assert scraped == set(SERVICE_DEPLOYMENTS)
    assert [(e["port"], e["path"]) for e in sm["spec"]["endpoints"]] == [("http", "/metrics")]
