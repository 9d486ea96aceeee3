"""docker-compose.yml: the topology, its wiring and its env names checked against the code (no engine here)."""

from __future__ import annotations

import re
import shutil
import subprocess
from typing import Any

import pytest

from tests.deploy.helpers import (
    COMPOSE_FILE,
    GUARDAD_SERVICES,
    ROOT,
    TARGET_ENV,
    compose_env,
    health_routes,
    interpolated_names,
    known_env,
    load_compose,
    resolve_defaults,
    split_target,
    validate_env,
)

EXPECTED = {*GUARDAD_SERVICES, "redis", "prometheus", "grafana"}
# Profile `cluster`: a 6-node Redis Cluster, the one-shot container forming it, and logic + gateway on it.
CLUSTER_NODES = {f"redis-node-{i}" for i in range(1, 7)}
CLUSTER_GUARD = {
    "logic-cluster": "logic",
    "gateway-cluster": "gateway",
}  # service -> the GuardAD part it runs
CLUSTER_PROFILE = {*CLUSTER_NODES, "redis-cluster-init", *CLUSTER_GUARD}
CONDITIONS = {"service_started", "service_healthy", "service_completed_successfully"}


@pytest.fixture(scope="module")
def services() -> dict[str, dict[str, Any]]:
    data = load_compose()
    assert isinstance(data.get("services"), dict)
    return data["services"]


def healthcheck_url(service: dict[str, Any]) -> str | None:
    test = service["healthcheck"]["test"]
    text = " ".join(test) if isinstance(test, list) else str(test)
    match = re.search(r"https?://[^'\"\s]+", text)
    return match.group(0) if match else None


def test_the_topology(services: dict[str, dict[str, Any]]) -> None:
    assert {name for name, s in services.items() if not s.get("profiles")} == EXPECTED
    assert {name for name, s in services.items() if s.get("profiles")} == CLUSTER_PROFILE
    assert all(services[name]["profiles"] == ["cluster"] for name in CLUSTER_PROFILE)


def test_every_service_has_an_image_and_a_healthcheck(services: dict[str, dict[str, Any]]) -> None:
    for name, service in services.items():
        assert service.get("image") or service.get("build"), name
        health = service.get("healthcheck")
        assert health and health.get("test") and not health.get("disable"), f"{name}: no healthcheck"


def test_guardad_services_share_the_image_and_serve_their_part(services: dict[str, dict[str, Any]]) -> None:
    parts = {**{name: name for name in GUARDAD_SERVICES}, **CLUSTER_GUARD}
    images = {services[name]["image"] for name in parts}
    assert len(images) == 1, images
    for name, part in parts.items():
        service = services[name]
        build = service["build"]
        context = ROOT / build.get("context", ".")
        assert (context / build.get("dockerfile", "Dockerfile")).is_file()
        assert service["command"] == ["serve", part]


def test_redis_has_no_persistence(services: dict[str, dict[str, Any]]) -> None:
    redis = services["redis"]
    assert redis["image"].split(":")[0] == "redis"
    command = [str(c) for c in redis["command"]]
    assert command[command.index("--save") + 1] == ""
    assert command[command.index("--appendonly") + 1] == "no"
    assert not redis.get("volumes")


def test_depends_on_conditions(services: dict[str, dict[str, Any]]) -> None:
    for name, service in services.items():
        depends = service.get("depends_on") or {}
        assert isinstance(depends, dict), f"{name}: depends_on must name conditions"
        for other, spec in depends.items():
            assert other in services, f"{name} depends on unknown {other}"
            assert spec.get("condition") in CONDITIONS
            if spec["condition"] == "service_healthy":
                assert services[other].get("healthcheck"), f"{other} has no healthcheck"
    gateway = services["gateway"]["depends_on"]
    assert {k for k, v in gateway.items() if v["condition"] == "service_healthy"} >= {
        "logic",
        "perception",
        "revision",
    }
    assert services["logic"]["depends_on"]["redis"]["condition"] == "service_healthy"


@pytest.mark.parametrize("name", GUARDAD_SERVICES)
def test_env_names_are_settings(services: dict[str, dict[str, Any]], name: str) -> None:
    env = compose_env(services[name])
    unknown = {k for k in env if k.startswith("GUARDAD_")} - known_env(name)
    assert not unknown, f"{name}: not settings of this service: {sorted(unknown)}"
    for value in env.values():
        for var in interpolated_names(value):
            if var.startswith("GUARDAD_"):
                assert var in known_env(name), f"{name}: ${{{var}}} is not a setting"


@pytest.mark.parametrize("name", GUARDAD_SERVICES)
def test_env_values_are_valid_settings(
    services: dict[str, dict[str, Any]], name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = {k: resolve_defaults(v) for k, v in compose_env(services[name]).items()}
    validate_env(name, env, monkeypatch)


@pytest.mark.parametrize("name", GUARDAD_SERVICES)
def test_healthchecks_hit_a_health_route_on_the_rest_port(
    services: dict[str, dict[str, Any]], name: str
) -> None:
    url = healthcheck_url(services[name])
    assert url, f"{name}: the healthcheck names no URL"
    match = re.fullmatch(r"http://(127\.0\.0\.1|localhost):(\d+)(/\S*)", url)
    assert match, url
    assert int(match.group(2)) == int(compose_env(services[name]).get("GUARDAD_PORT", "8080"))
    assert match.group(3) in health_routes()[name]
    assert match.group(3).startswith("/health/")


def test_gateway_targets_point_at_the_services_grpc_ports(services: dict[str, dict[str, Any]]) -> None:
    env = compose_env(services["gateway"])
    for var, target_service in TARGET_ENV.items():
        host, port = split_target(env[var])
        assert host == target_service
        assert port == int(compose_env(services[host]).get("GUARDAD_GRPC_PORT", "50051"))
    assert float(env["GUARDAD_GATEWAY_REMOTE_TIMEOUT_S"]) > 0


def test_gateway_publishes_its_ports_and_auth_stays_on(services: dict[str, dict[str, Any]]) -> None:
    gateway = services["gateway"]
    env = compose_env(gateway)
    published = {str(p).rsplit(":", 1)[-1] for p in gateway["ports"]}
    assert {env["GUARDAD_PORT"], env["GUARDAD_GRPC_PORT"]} <= published
    assert resolve_defaults(env["GUARDAD_GATEWAY_AUTH_DISABLED"]) == "false"
    for name in ("logic", "perception", "revision", "redis"):
        assert not services[name].get("ports"), f"{name} should stay internal"


def test_logic_uses_the_compose_redis(services: dict[str, dict[str, Any]]) -> None:
    env = compose_env(services["logic"])
    assert env["GUARDAD_LOGIC_STORE"] == "redis"
    match = re.fullmatch(r"redis://([^:/]+):(\d+)/\d+", env["GUARDAD_LOGIC_REDIS_URL"])
    assert match and match.group(1) == "redis" and match.group(2) == "6379"


def test_cluster_nodes_are_cluster_enabled_without_persistence(services: dict[str, dict[str, Any]]) -> None:
    for name in CLUSTER_NODES:
        node = services[name]
        assert node["image"].split(":")[0] == "redis"
        command = [str(c) for c in node["command"]]
        assert command[command.index("--cluster-enabled") + 1] == "yes"
        assert command[command.index("--save") + 1] == ""
        assert command[command.index("--appendonly") + 1] == "no"
        assert not node.get("volumes") and not node.get("ports"), f"{name} should stay internal"


def test_the_cluster_is_formed_once_before_the_guard_uses_it(services: dict[str, dict[str, Any]]) -> None:
    init = services["redis-cluster-init"]
    assert init["restart"] == "no"
    assert {n: d["condition"] for n, d in init["depends_on"].items()} == dict.fromkeys(
        CLUSTER_NODES, "service_healthy"
    )
    (script,) = init["command"]
    assert "--cluster create" in script and "--cluster-replicas 1" in script
    assert "getent hosts redis-node-$$n" in script and "for n in 1 2 3 4 5 6" in script  # all six nodes
    # Compose turns $$ into $; the script must then be valid shell.
    sh = shutil.which("sh")
    if sh:
        checked = subprocess.run([sh, "-n", "-c", script.replace("$$", "$")], capture_output=True, text=True)
        assert checked.returncode == 0, checked.stderr
    logic = services["logic-cluster"]["depends_on"]
    assert logic == {"redis-cluster-init": {"condition": "service_completed_successfully"}}
    gateway = services["gateway-cluster"]["depends_on"]
    assert {n: d["condition"] for n, d in gateway.items()} == dict.fromkeys(
        ("perception", "logic-cluster", "revision"), "service_healthy"
    )


@pytest.mark.parametrize("name", sorted(CLUSTER_GUARD))
def test_the_cluster_guard_runs_in_cluster_mode(
    services: dict[str, dict[str, Any]], name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    part = CLUSTER_GUARD[name]
    env = compose_env(services[name])
    assert not {k for k in env if k.startswith("GUARDAD_")} - known_env(part)
    validate_env(part, {k: resolve_defaults(v) for k, v in env.items()}, monkeypatch)  # the topology too
    assert env["GUARDAD_LOGIC_REDIS_MODE"] == "cluster"
    seeds = env["GUARDAD_LOGIC_REDIS_CLUSTER_NODES"].split(",")
    assert seeds and all(s.rsplit(":", 1)[0] in CLUSTER_NODES and s.endswith(":6379") for s in seeds)
    url = healthcheck_url(services[name])
    assert (
        url
        and url.endswith("/health/ready")
        and url.rsplit("/health", 1)[0].endswith(f":{env['GUARDAD_PORT']}")
    )
    if part == "logic":
        assert env["GUARDAD_LOGIC_STORE"] == "redis"
    else:
        assert (
            env["GUARDAD_GATEWAY_HISTORY_STORE"] == "redis" and "GUARDAD_GATEWAY_HISTORY_REDIS_URL" not in env
        )
        assert split_target(env["GUARDAD_GATEWAY_LOGIC_TARGET"]) == ("logic-cluster", 50051)
        for var in ("GUARDAD_GATEWAY_PERCEPTION_TARGET", "GUARDAD_GATEWAY_REVISION_TARGET"):
            assert env[var] == compose_env(services["gateway"])[var]  # shared with the standalone stack
        assert resolve_defaults(env["GUARDAD_GATEWAY_AUTH_DISABLED"]) == "false"
        published = {str(p).split(":", 1)[0] for p in services[name]["ports"]}
        assert not published & {str(p).split(":", 1)[0] for p in services["gateway"]["ports"]}


def test_mounted_files_exist(services: dict[str, dict[str, Any]]) -> None:
    for name, service in services.items():
        for volume in service.get("volumes") or []:
            source = str(volume).split(":", 1)[0]
            if source.startswith("./"):
                assert (ROOT / source).exists(), f"{name}: {source} is missing"


def _compose_cli() -> list[str] | None:
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "compose", "version"], capture_output=True).returncode == 0:
        return [docker, "compose"]
    legacy = shutil.which("docker-compose")
    if legacy and subprocess.run([legacy, "version"], capture_output=True).returncode == 0:
        return [legacy]
    return None


def test_docker_compose_config() -> None:
    cli = _compose_cli()
    if cli is None:
        pytest.skip("no working `docker compose` / `docker-compose` CLI here; the structure is checked above")
    # `config` only parses and interpolates: it needs no Docker engine.
    result = subprocess.run(
        [*cli, "-f", str(COMPOSE_FILE), "config", "-q"], capture_output=True, text=True, cwd=ROOT
    )
    assert result.returncode == 0, result.stderr
