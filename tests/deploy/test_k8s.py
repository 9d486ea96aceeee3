"""deploy/k8s: every manifest parses, and its probes, ports, env, selectors and targets match the code and each
other (there is no cluster here; `kubectl kustomize` runs when kubectl is installed)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path, PurePosixPath
from typing import Any

import pytest
import yaml

from services.gateway.auth import ApiKeyAuth
from services.gateway.settings import GatewaySettings
from tests.deploy.helpers import (
    GUARDAD_SERVICES,
    K8S,
    ROOT,
    TARGET_ENV,
    health_routes,
    k8s_documents,
    known_env,
    load_yaml,
    split_target,
    validate_env,
)

API_VERSIONS = {
    "Namespace": "v1",
    "Service": "v1",
    "ConfigMap": "v1",
    "Secret": "v1",
    "Deployment": "apps/v1",
    "StatefulSet": "apps/v1",
    "HorizontalPodAutoscaler": "autoscaling/v2",
    "PodDisruptionBudget": "policy/v1",
    "NetworkPolicy": "networking.k8s.io/v1",
}
SECRET_EXAMPLE = K8S / "secret-api-keys.example.yaml"
SHIPPED_RULES = ROOT / "services" / "logic" / "rulesets" / "default.mln"
DNS_LABEL = re.compile(r"[a-z0-9]([-a-z0-9]*[a-z0-9])?")


@pytest.fixture(scope="module")
def kustomization() -> dict[str, Any]:
    data = load_yaml(K8S / "kustomization.yaml")
    assert isinstance(data, dict)
    return data


@pytest.fixture(scope="module")
def docs(kustomization: dict[str, Any]) -> list[dict[str, Any]]:
    """The documents kustomize applies (the Secret example is applied by hand, see its header)."""
    out: list[dict[str, Any]] = []
    for resource in kustomization["resources"]:
        with (K8S / resource).open(encoding="utf-8") as f:
            out.extend(doc for doc in yaml.safe_load_all(f) if doc is not None)
    return out


def by_kind(docs: list[dict[str, Any]], kind: str) -> dict[str, dict[str, Any]]:
    return {d["metadata"]["name"]: d for d in docs if d["kind"] == kind}


def workloads(docs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {**by_kind(docs, "Deployment"), **by_kind(docs, "StatefulSet")}


def env_of(container: dict[str, Any]) -> dict[str, str]:
    env: dict[str, str] = {}
    for item in container.get("env") or []:
        assert "value" in item or "valueFrom" in item, item
        env[item["name"]] = str(item.get("value", ""))
    return env


def matches(selector: dict[str, str], labels: dict[str, str]) -> bool:
    return bool(selector) and all(labels.get(k) == v for k, v in selector.items())


def test_every_manifest_is_well_formed() -> None:
    seen = list(k8s_documents())
    assert seen
    for path, doc in seen:
        where = path.relative_to(ROOT)
        kind = doc.get("kind")
        assert kind in API_VERSIONS, f"{where}: unexpected kind {kind!r}"
        assert doc.get("apiVersion") == API_VERSIONS[kind], f"{where}: {kind} apiVersion"
        name = doc.get("metadata", {}).get("name")
        assert isinstance(name, str) and DNS_LABEL.fullmatch(name), f"{where}: metadata.name {name!r}"


def test_kustomization_lists_every_manifest_but_the_secret_example(kustomization: dict[str, Any]) -> None:
    assert kustomization["apiVersion"] == "kustomize.config.k8s.io/v1beta1"
    assert kustomization["kind"] == "Kustomization"
    manifests = {p.name for p in K8S.glob("*.yaml")} - {"kustomization.yaml", SECRET_EXAMPLE.name}
    assert set(kustomization["resources"]) == manifests
    by_name = {doc["metadata"]["name"]: doc for _, doc in k8s_documents() if doc["kind"] == "Namespace"}
    assert kustomization["namespace"] in by_name


def test_the_expected_objects(docs: list[dict[str, Any]]) -> None:
    assert set(workloads(docs)) == {*GUARDAD_SERVICES, "redis"}
    assert set(by_kind(docs, "Service")) == {*GUARDAD_SERVICES, "redis"}
    assert set(by_kind(docs, "HorizontalPodAutoscaler")) == {"gateway", "perception"}
    assert set(by_kind(docs, "PodDisruptionBudget")) == {"gateway", "logic"}


def _selected(selector: dict[str, Any], docs: list[dict[str, Any]]) -> set[str]:
    """The workloads whose pods a label selector (matchLabels and In expressions) selects."""
    out = set()
    for name, workload in workloads(docs).items():
        labels = workload["spec"]["template"]["metadata"]["labels"]
        ok = all(labels.get(k) == v for k, v in selector.get("matchLabels", {}).items())
        for expr in selector.get("matchExpressions", []):
            assert expr["operator"] == "In", expr
            ok = ok and labels.get(expr["key"]) in expr["values"]
        if ok and selector:
            out.add(name)
    return out


def _container_ports(workload: dict[str, Any]) -> set[str]:
    return {p["name"] for c in workload["spec"]["template"]["spec"]["containers"] for p in c.get("ports", [])}


def test_network_policies_let_only_gateways_reach_the_services_and_only_logic_and_gateways_redis(
    docs: list[dict[str, Any]],
) -> None:
    """Who may connect to each workload, from the policies that select it (a workload no policy selects is
    open: only the gateway may be), on ports its containers name."""
    policies = by_kind(docs, "NetworkPolicy")
    reachers: dict[str, dict[str, set[str]]] = {}  # workload -> port -> workloads allowed in
    for name, policy in policies.items():
        spec = policy["spec"]
        assert spec["policyTypes"] == ["Ingress"], name
        for target in _selected(spec["podSelector"], docs):
            allowed = reachers.setdefault(target, {})
            for rule in spec["ingress"]:
                ports = {p["port"] for p in rule["ports"]}
                assert ports <= _container_ports(workloads(docs)[target]), f"{name}: {ports} on {target}"
                sources: set[str] = set()
                for peer in rule["from"]:
                    found = _selected(peer["podSelector"], docs)
                    if "namespaceSelector" in peer:  # another namespace's Prometheus, by its label
                        assert peer["podSelector"] == {
                            "matchLabels": {"app.kubernetes.io/name": "prometheus"}
                        }
                        found = {"prometheus"}
                    assert found, f"{name}: {peer} selects nothing"
                    sources |= found
                for port in ports:
                    allowed.setdefault(port, set()).update(sources)
    assert set(workloads(docs)) - set(reachers) == {"gateway"}, "only the gateway is open to all"
    for service in ("logic", "perception", "revision"):
        assert reachers[service] == {"grpc": {"gateway"}, "http": {"gateway", "prometheus"}}, service
    assert reachers["redis"] == {"redis": {"logic", "gateway"}}


def test_rules_configmap_is_generated_from_the_shipped_rules(
    kustomization: dict[str, Any], docs: list[dict[str, Any]]
) -> None:
    (generator,) = [g for g in kustomization["configMapGenerator"] if g["name"] == "guardad-rules"]
    (entry,) = generator["files"]
    key, _, source = entry.partition("=")
    assert key == "default.mln"
    assert (K8S / source).read_bytes() == SHIPPED_RULES.read_bytes(), (
        f"deploy/k8s/{source} must be a copy of {SHIPPED_RULES.relative_to(ROOT)}: copy it again"
    )
    logic = workloads(docs)["logic"]["spec"]["template"]["spec"]
    rules_path = PurePosixPath(env_of(logic["containers"][0])["GUARDAD_LOGIC_RULES_PATH"])
    (volume,) = [v for v in logic["volumes"] if v.get("configMap", {}).get("name") == "guardad-rules"]
    (mount,) = [m for m in logic["containers"][0]["volumeMounts"] if m["name"] == volume["name"]]
    assert PurePosixPath(mount["mountPath"]) == rules_path.parent
    assert rules_path.name == key


def test_deployments_select_their_pods(docs: list[dict[str, Any]]) -> None:
    for name, deployment in workloads(docs).items():
        selector = deployment["spec"]["selector"]["matchLabels"]
        assert matches(selector, deployment["spec"]["template"]["metadata"]["labels"]), name


@pytest.mark.parametrize("name", GUARDAD_SERVICES)
def test_guardad_deployment(docs: list[dict[str, Any]], name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    pod = workloads(docs)[name]["spec"]["template"]["spec"]
    (container,) = pod["containers"]
    assert container["image"].split(":")[0] == "guardad"
    assert container["args"] == ["serve", name]
    env = env_of(container)

    unknown = {k for k in env if k.startswith("GUARDAD_")} - known_env(name)
    assert not unknown, f"{name}: not settings of this service: {sorted(unknown)}"
    validate_env(name, env, monkeypatch)

    ports = {p["name"]: p["containerPort"] for p in container["ports"]}
    assert ports == {"http": int(env["GUARDAD_PORT"]), "grpc": int(env["GUARDAD_GRPC_PORT"])}
    assert env["GUARDAD_HOST"] == "0.0.0.0"

    routes = health_routes()[name]
    for probe, path in (("readinessProbe", "/health/ready"), ("livenessProbe", "/health/live")):
        get = container[probe]["httpGet"]
        assert get["path"] == path and path in routes, f"{name}.{probe}"
        assert get["port"] in ports or get["port"] in ports.values()
    startup = container.get("startupProbe", {}).get("httpGet")
    if startup:
        assert startup["path"] in routes
    # Dependency health is reported, not probed: a Redis blip must not take every replica out of the Service.
    probed = {
        container[p]["httpGet"]["path"]
        for p in ("startupProbe", "readinessProbe", "livenessProbe")
        if p in container
    }
    assert "/health/deps" not in probed

    for part in ("requests", "limits"):
        assert {"cpu", "memory"} <= set(container["resources"][part]), f"{name}: resources.{part}"
    assert pod["securityContext"]["runAsNonRoot"] is True
    assert container["securityContext"]["allowPrivilegeEscalation"] is False


def test_gateway_is_wired_to_the_services(docs: list[dict[str, Any]]) -> None:
    services = by_kind(docs, "Service")
    (container,) = workloads(docs)["gateway"]["spec"]["template"]["spec"]["containers"]
    env = env_of(container)
    for var, target in TARGET_ENV.items():
        # dns:/// and a headless Service: the round_robin client sees every replica, not one ClusterIP.
        assert env[var].startswith("dns:///"), f"{var}: {env[var]!r} is not a dns:/// target"
        host, port = split_target(env[var])
        assert host == target
        assert services[host]["spec"].get("clusterIP") == "None", f"Service {host} is not headless"
        grpc = [p for p in services[host]["spec"]["ports"] if p["name"] == "grpc"]
        assert grpc and grpc[0]["port"] == port, f"{var}: Service {host} has no grpc port {port}"
    assert float(env["GUARDAD_GATEWAY_REMOTE_TIMEOUT_S"]) > 0
    assert "GUARDAD_GATEWAY_AUTH_DISABLED" not in env


def test_logic_uses_the_redis_service(docs: list[dict[str, Any]]) -> None:
    (container,) = workloads(docs)["logic"]["spec"]["template"]["spec"]["containers"]
    env = env_of(container)
    assert env["GUARDAD_LOGIC_STORE"] == "redis"
    match = re.fullmatch(r"redis://([^:/]+):(\d+)/\d+", env["GUARDAD_LOGIC_REDIS_URL"])
    assert match
    (port,) = by_kind(docs, "Service")[match.group(1)]["spec"]["ports"]
    assert port["port"] == int(match.group(2))


def test_services_select_existing_pods_and_ports(docs: list[dict[str, Any]]) -> None:
    pods = {name: d["spec"]["template"] for name, d in workloads(docs).items()}
    for name, service in by_kind(docs, "Service").items():
        spec = service["spec"]
        assert spec.get("type", "ClusterIP") == "ClusterIP"
        selected = [p for p in pods.values() if matches(spec["selector"], p["metadata"]["labels"])]
        assert len(selected) == 1, f"Service {name} selects {len(selected)} workloads"
        container_ports = {
            (p.get("name"), p["containerPort"]) for c in selected[0]["spec"]["containers"] for p in c["ports"]
        }
        for port in spec["ports"]:
            target = port.get("targetPort", port["port"])
            assert any(target in pair for pair in container_ports), f"Service {name}: targetPort {target}"
        if name in GUARDAD_SERVICES:
            assert {p["name"] for p in spec["ports"]} == {"http", "grpc"}


def test_hpas_and_pdbs_target_existing_deployments(docs: list[dict[str, Any]]) -> None:
    deployments = workloads(docs)
    for name, hpa in by_kind(docs, "HorizontalPodAutoscaler").items():
        ref = hpa["spec"]["scaleTargetRef"]
        assert ref["kind"] == "Deployment" and ref["apiVersion"] == "apps/v1"
        assert ref["name"] in deployments, name
        assert 1 <= hpa["spec"]["minReplicas"] <= hpa["spec"]["maxReplicas"]
        (metric,) = hpa["spec"]["metrics"]
        assert metric["resource"]["name"] == "cpu"
        # CPU utilisation is relative to the requests, so the target must request CPU.
        (container,) = deployments[ref["name"]]["spec"]["template"]["spec"]["containers"]
        assert "cpu" in container["resources"]["requests"]
    for name, pdb in by_kind(docs, "PodDisruptionBudget").items():
        selector = pdb["spec"]["selector"]["matchLabels"]
        targets = [
            d for d in deployments.values() if matches(selector, d["spec"]["template"]["metadata"]["labels"])
        ]
        assert len(targets) == 1, name
        replicas = targets[0]["spec"].get("replicas", 1)
        assert pdb["spec"]["minAvailable"] < replicas, f"{name}: the PDB would block every eviction"


def test_redis_has_no_persistence(docs: list[dict[str, Any]]) -> None:
    redis = workloads(docs)["redis"]["spec"]["template"]["spec"]
    (container,) = redis["containers"]
    args = [str(a) for a in container.get("args", [])]
    assert args[args.index("--save") + 1] == "" and args[args.index("--appendonly") + 1] == "no"
    assert all("persistentVolumeClaim" not in v for v in redis.get("volumes", []))


def test_api_key_secret_template(docs: list[dict[str, Any]], tmp_path: Path) -> None:
    secret = load_yaml(SECRET_EXAMPLE)
    assert secret["kind"] == "Secret" and secret["apiVersion"] == "v1"
    pod = workloads(docs)["gateway"]["spec"]["template"]["spec"]
    (container,) = pod["containers"]
    keys_file = PurePosixPath(env_of(container)["GUARDAD_GATEWAY_API_KEYS_FILE"])
    (volume,) = [v for v in pod["volumes"] if "secret" in v]
    assert volume["secret"]["secretName"] == secret["metadata"]["name"]
    (mount,) = [m for m in container["volumeMounts"] if m["name"] == volume["name"]]
    assert PurePosixPath(mount["mountPath"]) == keys_file.parent
    assert set(secret["stringData"]) == {keys_file.name}
    # The template's content is a valid keys file, and its only key is an obvious placeholder.
    path = tmp_path / keys_file.name
    path.write_text(secret["stringData"][keys_file.name], encoding="utf-8")
    auth = ApiKeyAuth.from_settings(GatewaySettings(api_keys_file=path))
    assert auth.tenant("Bearer REPLACE_WITH_A_LONG_RANDOM_KEY") == "tenant-a"


def test_kubectl_kustomize_builds() -> None:
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        pytest.skip("kubectl is not installed; the manifests are checked above")
    result = subprocess.run([kubectl, "kustomize", str(K8S)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    built = [d for d in yaml.safe_load_all(result.stdout) if d]
    (configmap,) = [d for d in built if d["kind"] == "ConfigMap"]
    assert configmap["metadata"]["name"].startswith("guardad-rules-")
    assert configmap["data"]["default.mln"] == SHIPPED_RULES.read_text(encoding="utf-8")
    logic = next(d for d in built if d["kind"] == "Deployment" and d["metadata"]["name"] == "logic")
    names = {v.get("configMap", {}).get("name") for v in logic["spec"]["template"]["spec"]["volumes"]}
    assert configmap["metadata"]["name"] in names, "the generated name must reach the logic Deployment"
    for doc in built:
        if doc["kind"] != "Namespace":
            assert doc["metadata"]["namespace"] == "guardad"
        for container in doc.get("spec", {}).get("template", {}).get("spec", {}).get("containers", []):
            assert ":" in container["image"], f"{container['name']}: the image has no tag"
