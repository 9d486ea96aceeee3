"""deploy/k8s: every manifest parses, and its probes, ports, env, selectors and targets match the code and each
other, for both choices of Redis (the redis-sentinel and redis-external components); there is no cluster
here; `kubectl kustomize` runs when kubectl is installed."""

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
from services.logic.settings import LogicSettings
from services.logic.store.topology import RedisTopology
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
# The choices of Redis: kustomize components under deploy/k8s, one named in kustomization.yaml's components.
VARIANTS = ("redis-sentinel", "redis-external")
REDIS_SECRET_EXAMPLE = K8S / "redis-external" / "secret-redis.example.yaml"
CREDENTIALS_IN_URL = re.compile(r"://[^/@\s]*:[^/@\s]+@")
SHIPPED_RULES = ROOT / "services" / "logic" / "rulesets" / "default.mln"
DNS_LABEL = re.compile(r"[a-z0-9]([-a-z0-9]*[a-z0-9])?")


@pytest.fixture(scope="module")
def kustomization() -> dict[str, Any]:
    data = load_yaml(K8S / "kustomization.yaml")
    assert isinstance(data, dict)
    return data


def generated(kustomization: dict[str, Any], root: Path) -> list[dict[str, Any]]:
    """The ConfigMaps a kustomization's configMapGenerator makes (unhashed names; env files and files)."""
    out: list[dict[str, Any]] = []
    for generator in kustomization.get("configMapGenerator", []):
        data: dict[str, str] = {}
        for env_file in generator.get("envs", []):
            for line in (root / env_file).read_text(encoding="utf-8").splitlines():
                if line.strip() and not line.lstrip().startswith("#"):
                    key, _, value = line.partition("=")
                    data[key.strip()] = value
        for entry in generator.get("files", []):
            key, _, source = entry.rpartition("=")
            data[key or PurePosixPath(source).name] = (root / source).read_text(encoding="utf-8")
        out.append(
            {"apiVersion": "v1", "kind": "ConfigMap", "metadata": {"name": generator["name"]}, "data": data}
        )
    return out


def resources(kustomization: dict[str, Any], root: Path) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for resource in kustomization.get("resources", []):
        with (root / resource).open(encoding="utf-8") as f:
            out.extend(doc for doc in yaml.safe_load_all(f) if doc is not None)
    return out + generated(kustomization, root)


def build(variant: str) -> list[dict[str, Any]]:
    """The documents kustomize applies with ``variant`` as the Redis component (the Secret examples are
    applied by hand, see their headers)."""
    top = load_yaml(K8S / "kustomization.yaml")
    component = load_yaml(K8S / variant / "kustomization.yaml")
    assert component["kind"] == "Component", variant
    return resources(top, K8S) + resources(component, K8S / variant)


@pytest.fixture(scope="module", params=VARIANTS)
def variant(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture(scope="module")
def docs(variant: str) -> list[dict[str, Any]]:
    return build(variant)


def by_kind(docs: list[dict[str, Any]], kind: str) -> dict[str, dict[str, Any]]:
    return {d["metadata"]["name"]: d for d in docs if d["kind"] == kind}


def workloads(docs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {**by_kind(docs, "Deployment"), **by_kind(docs, "StatefulSet")}


def env_of(container: dict[str, Any], docs: list[dict[str, Any]]) -> dict[str, str]:
    """The container's literal environment: its envFrom ConfigMaps (from ``docs``), then its ``value`` items.
    Items from a Secret are left out (their value is not in the manifests): see :func:`secret_refs`."""
    configmaps = by_kind(docs, "ConfigMap")
    env: dict[str, str] = {}
    for source in container.get("envFrom") or []:
        assert set(source) == {"configMapRef"}, f"{container['name']}: envFrom {source} (only ConfigMaps)"
        env.update(configmaps[source["configMapRef"]["name"]]["data"])
    for item in container.get("env") or []:
        assert "value" in item or "valueFrom" in item, item
        if "value" in item:
            env[item["name"]] = str(item["value"])
        else:
            assert set(item["valueFrom"]) == {"secretKeyRef"}, item
    return env


def secret_refs(container: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Environment name -> its secretKeyRef (name, key, optional)."""
    return {
        item["name"]: item["valueFrom"]["secretKeyRef"]
        for item in container.get("env") or []
        if "secretKeyRef" in item.get("valueFrom", {})
    }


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


def test_kustomization_lists_every_manifest_but_the_secret_examples(kustomization: dict[str, Any]) -> None:
    assert kustomization["apiVersion"] == "kustomize.config.k8s.io/v1beta1"
    assert kustomization["kind"] == "Kustomization"
    manifests = {p.name for p in K8S.glob("*.yaml")} - {"kustomization.yaml", SECRET_EXAMPLE.name}
    assert set(kustomization["resources"]) == manifests
    # Exactly one choice of Redis, and every choice a component listing its own manifests.
    (chosen,) = kustomization["components"]
    assert chosen in VARIANTS
    for variant in VARIANTS:
        component = load_yaml(K8S / variant / "kustomization.yaml")
        assert component["apiVersion"] == "kustomize.config.k8s.io/v1alpha1"
        assert component["kind"] == "Component"
        mine = {p.name for p in (K8S / variant).glob("*.yaml")} - {"kustomization.yaml"}
        assert set(component.get("resources", [])) == {m for m in mine if not m.endswith(".example.yaml")}
    by_name = {doc["metadata"]["name"]: doc for _, doc in k8s_documents() if doc["kind"] == "Namespace"}
    assert kustomization["namespace"] in by_name


def test_the_expected_objects(docs: list[dict[str, Any]], variant: str) -> None:
    redis = {"redis"} if variant == "redis-sentinel" else set()  # external: no Redis pod at all
    assert set(workloads(docs)) == {*GUARDAD_SERVICES, *redis}
    assert set(by_kind(docs, "StatefulSet")) == redis
    assert set(by_kind(docs, "Service")) == {*GUARDAD_SERVICES, *redis}
    assert set(by_kind(docs, "HorizontalPodAutoscaler")) == {"gateway", "perception"}
    assert set(by_kind(docs, "PodDisruptionBudget")) == {"gateway", "logic", *redis}
    assert set(by_kind(docs, "ConfigMap")) == {"guardad-rules", "guardad-redis"} | (
        {"redis-config"} if redis else set()
    )
    assert not by_kind(docs, "Secret"), "Secrets are created by hand (the examples), never applied"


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
    docs: list[dict[str, Any]], variant: str
) -> None:
    """Who may connect to each workload, from the policies that select it (a workload no policy selects is
    open: only the gateway may be), on ports its containers name. The Redis pods also reach each other
    (replication, the sentinels)."""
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
    if variant == "redis-sentinel":
        peers = {"logic", "gateway", "redis"}
        assert reachers["redis"] == {"redis": peers, "sentinel": peers}
    else:
        assert "redis" not in reachers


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
    rules_path = PurePosixPath(env_of(logic["containers"][0], docs)["GUARDAD_LOGIC_RULES_PATH"])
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
    env = env_of(container, docs)

    named = {*env, *secret_refs(container)}
    unknown = {k for k in named if k.startswith("GUARDAD_")} - known_env(name)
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
    env = env_of(container, docs)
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


def _redis_topology(env: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> RedisTopology:
    validate_env("logic", env, monkeypatch)
    return LogicSettings().redis_topology


def test_gateway_and_logic_use_the_chosen_redis(
    docs: list[dict[str, Any]], variant: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Logic (session windows) and the gateway (the inspector's history) read the same Redis topology, the
    variant's endpoints, from the generated ConfigMap; credentials only from the hand-made Secret."""
    containers = {
        n: workloads(docs)[n]["spec"]["template"]["spec"]["containers"][0] for n in ("logic", "gateway")
    }
    envs = {n: env_of(c, docs) for n, c in containers.items()}
    assert envs["logic"]["GUARDAD_LOGIC_STORE"] == "redis"
    assert envs["gateway"]["GUARDAD_GATEWAY_HISTORY_STORE"] == "redis"
    # No Redis of its own for the history: it follows GUARDAD_LOGIC_REDIS_MODE and its endpoints.
    assert "GUARDAD_GATEWAY_HISTORY_REDIS_URL" not in envs["gateway"]
    redis_env = {
        n: {k: v for k, v in e.items() if k.startswith("GUARDAD_LOGIC_REDIS_")} for n, e in envs.items()
    }
    assert redis_env["logic"] == redis_env["gateway"] and redis_env["logic"]
    example = load_yaml(REDIS_SECRET_EXAMPLE)
    for name, container in containers.items():
        refs = secret_refs(container)
        assert set(refs) == {"GUARDAD_LOGIC_REDIS_URL", "GUARDAD_LOGIC_REDIS_SENTINEL_PASSWORD"}, name
        for ref in refs.values():
            assert ref["name"] == example["metadata"]["name"] and ref["optional"] is True, (name, ref)
        assert refs["GUARDAD_LOGIC_REDIS_URL"]["key"] in example["stringData"]
    topology = _redis_topology(redis_env["logic"], monkeypatch)
    if variant == "redis-external":
        assert topology.mode in ("cluster", "sentinel")
        assert topology.cluster_nodes or topology.sentinels
        return
    # In the cluster: every pod's sentinel, by its name under the StatefulSet's headless Service.
    (statefulset,) = by_kind(docs, "StatefulSet").values()
    spec = statefulset["spec"]
    service = by_kind(docs, "Service")[spec["serviceName"]]["spec"]
    assert service["clusterIP"] == "None"
    (port,) = [p["port"] for p in service["ports"] if p["name"] == "sentinel"]
    assert topology.mode == "sentinel"
    name = statefulset["metadata"]["name"]
    assert list(topology.sentinels) == [
        f"{name}-{i}.{spec['serviceName']}:{port}" for i in range(spec["replicas"])
    ]
    # The start scripts' view of the same StatefulSet (both containers alike).
    pod_env = [env_of(c, docs) for c in spec["template"]["spec"]["containers"]]
    assert all(e == pod_env[0] for e in pod_env)
    assert pod_env[0] == {
        "STATEFULSET": name,
        "HEADLESS_SERVICE": spec["serviceName"],
        "REPLICAS": str(spec["replicas"]),
        "SERVICE": topology.sentinel_service,
    }


def test_no_secret_inline(docs: list[dict[str, Any]]) -> None:
    """No password or credential URL in any manifest's environment or ConfigMap: they come from Secrets."""
    for name, workload in workloads(docs).items():
        for container in workload["spec"]["template"]["spec"]["containers"]:
            for key, value in env_of(container, docs).items():
                assert not CREDENTIALS_IN_URL.search(value), f"{name}: {key} holds credentials"
                assert not re.search(r"PASSWORD|TOKEN|SECRET", key) or not value, f"{name}: {key} is inline"
    for name, configmap in by_kind(docs, "ConfigMap").items():
        for key, value in configmap["data"].items():
            assert not CREDENTIALS_IN_URL.search(value), f"ConfigMap {name}: {key} holds credentials"
            assert not re.search(r"requirepass|masterauth|auth-pass", value), f"ConfigMap {name}: {key}"


def test_in_cluster_redis_survives_a_pod_or_node_loss() -> None:
    """The StatefulSet variant: an odd number of pods, one per node, a disruption budget that keeps the
    sentinels' quorum, data on claims, and the probes, mounts and files its start scripts use."""
    docs = build("redis-sentinel")
    (statefulset,) = by_kind(docs, "StatefulSet").values()
    spec = statefulset["spec"]
    pod = spec["template"]["spec"]
    labels = spec["template"]["metadata"]["labels"]
    assert spec["replicas"] >= 3 and spec["replicas"] % 2 == 1
    (anti,) = pod["affinity"]["podAntiAffinity"]["requiredDuringSchedulingIgnoredDuringExecution"]
    assert anti["topologyKey"] == "kubernetes.io/hostname" and matches(
        anti["labelSelector"]["matchLabels"], labels
    )
    assert by_kind(docs, "Service")[spec["serviceName"]]["spec"]["publishNotReadyAddresses"] is True
    files = by_kind(docs, "ConfigMap")["redis-config"]["data"]
    monitor = re.search(r"sentinel monitor \$SERVICE \$master 6379 (\d+)", files["start-sentinel.sh"])
    assert monitor, "start-sentinel.sh does not monitor the master"
    quorum = int(monitor[1])
    assert spec["replicas"] // 2 + 1 == quorum
    pdb = by_kind(docs, "PodDisruptionBudget")["redis"]["spec"]
    assert matches(pdb["selector"]["matchLabels"], labels) and pdb["minAvailable"] >= quorum
    (claim,) = spec["volumeClaimTemplates"]
    assert claim["spec"]["resources"]["requests"]["storage"]
    conf = dict(
        line.split(None, 1) for line in files["redis.conf"].splitlines() if line and not line.startswith("#")
    )
    assert conf["appendonly"] == "yes"
    volumes = {v["name"]: v for v in pod["volumes"]}
    assert volumes["config"]["configMap"]["name"] == "redis-config"
    for container in pod["containers"]:
        assert container["securityContext"]["readOnlyRootFilesystem"] is True
        mounts = {m["name"]: m["mountPath"] for m in container["volumeMounts"]}
        script = PurePosixPath(container["command"][-1])
        assert script.parent == PurePosixPath(mounts["config"]) and script.name in files, container["name"]
        assert "readinessProbe" in container and "livenessProbe" in container, container["name"]
        for probe in ("readinessProbe", "livenessProbe"):
            port = container[probe].get("tcpSocket", {}).get("port")
            assert port is None or port in {p["name"] for p in container["ports"]}
            command = container[probe].get("exec", {}).get("command", [])
            if command[:1] == ["sh"]:  # a script of the ConfigMap
                probed = PurePosixPath(command[1])
                assert probed.parent == PurePosixPath(mounts["config"]) and probed.name in files, command
    mounts = {c["name"]: {m["name"]: m["mountPath"] for m in c["volumeMounts"]} for c in pod["containers"]}
    assert mounts["redis"]["data"] == conf["dir"] and claim["metadata"]["name"] == "data"
    assert "emptyDir" in volumes["sentinel"] and mounts["sentinel"]["sentinel"] == "/sentinel"
    assert "/sentinel/sentinel.conf" in files["start-sentinel.sh"]
    for start in ("start-redis.sh", "start-sentinel.sh"):
        assert ". /etc/redis/find-master.sh" in files[start] and mounts["redis"]["config"] == "/etc/redis"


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


def test_api_key_secret_template(docs: list[dict[str, Any]], tmp_path: Path) -> None:
    secret = load_yaml(SECRET_EXAMPLE)
    assert secret["kind"] == "Secret" and secret["apiVersion"] == "v1"
    pod = workloads(docs)["gateway"]["spec"]["template"]["spec"]
    (container,) = pod["containers"]
    keys_file = PurePosixPath(env_of(container, docs)["GUARDAD_GATEWAY_API_KEYS_FILE"])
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


def _kustomize(variant: str, tmp_path: Path) -> list[dict[str, Any]]:
    """``kubectl kustomize`` of deploy/k8s with ``variant`` chosen (a copy with its components line changed)."""
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        pytest.skip("kubectl is not installed; the manifests are checked above")
    root = tmp_path / "k8s"
    shutil.copytree(K8S, root)
    kustomization = load_yaml(root / "kustomization.yaml")
    kustomization["components"] = [variant]
    (root / "kustomization.yaml").write_text(yaml.safe_dump(kustomization), encoding="utf-8")
    result = subprocess.run([kubectl, "kustomize", str(root)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return [d for d in yaml.safe_load_all(result.stdout) if d]


@pytest.mark.parametrize("variant", VARIANTS)
def test_kubectl_kustomize_builds(variant: str, tmp_path: Path) -> None:
    built = _kustomize(variant, tmp_path)
    # What kustomize builds is what the tests above check (generated names get a content hash).
    configmaps = {d["metadata"]["name"].rsplit("-", 1)[0]: d for d in built if d["kind"] == "ConfigMap"}
    expected = build(variant)
    assert {(d["kind"], d["metadata"]["name"]) for d in built if d["kind"] != "ConfigMap"} == {
        (d["kind"], d["metadata"]["name"]) for d in expected if d["kind"] != "ConfigMap"
    }
    assert {k: v["data"] for k, v in configmaps.items()} == {
        d["metadata"]["name"]: d["data"] for d in by_kind(expected, "ConfigMap").values()
    }
    assert configmaps["guardad-rules"]["data"]["default.mln"] == SHIPPED_RULES.read_text(encoding="utf-8")
    deployments = {d["metadata"]["name"]: d for d in built if d["kind"] == "Deployment"}
    logic = deployments["logic"]["spec"]["template"]["spec"]
    names = {v.get("configMap", {}).get("name") for v in logic["volumes"]}
    assert configmaps["guardad-rules"]["metadata"]["name"] in names, "the generated name must reach logic"
    for name in ("logic", "gateway"):
        (container,) = deployments[name]["spec"]["template"]["spec"]["containers"]
        refs = [s["configMapRef"]["name"] for s in container["envFrom"]]
        assert refs == [configmaps["guardad-redis"]["metadata"]["name"]], f"{name}: {refs}"
    for doc in built:
        if doc["kind"] != "Namespace":
            assert doc["metadata"]["namespace"] == "guardad"
        for container in doc.get("spec", {}).get("template", {}).get("spec", {}).get("containers", []):
            assert ":" in container["image"], f"{container['name']}: the image has no tag"
