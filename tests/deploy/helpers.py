"""What the deployment files are checked against: the real settings, routes and metrics of the code."""

from __future__ import annotations

import asyncio
import os
import re
from collections.abc import Iterator
from functools import cache
from pathlib import Path
from typing import Any

import yaml
from pydantic_settings import BaseSettings

from services.core.settings import ServerSettings
from services.gateway.settings import GatewaySettings
from services.logic.settings import LogicSettings
from services.perception.settings import PerceptionSettings
from services.revision.settings import RevisionSettings

ROOT = Path(__file__).resolve().parents[2]
K8S = ROOT / "deploy" / "k8s"
COMPOSE_FILE = ROOT / "docker-compose.yml"

GUARDAD_SERVICES = ("gateway", "logic", "perception", "revision")

# The settings each service process reads (besides ServerSettings): every GUARDAD_* variable a deployment file
# sets for a service must be one of these classes' environment names.
SERVICE_SETTINGS: dict[str, tuple[type[BaseSettings], ...]] = {
    "gateway": (ServerSettings, GatewaySettings, LogicSettings, RevisionSettings, PerceptionSettings),
    "logic": (ServerSettings, LogicSettings),
    "perception": (ServerSettings, PerceptionSettings),
    "revision": (ServerSettings, RevisionSettings),
}

# Remote mode (issue #6): gRPC host:port of each service (empty = in process) and the remote call timeout. While
# the gateway settings do not have them yet, these documented names are accepted as they are.
REMOTE_GATEWAY_ENV = frozenset(
    {
        "GUARDAD_GATEWAY_LOGIC_TARGET",
        "GUARDAD_GATEWAY_PERCEPTION_TARGET",
        "GUARDAD_GATEWAY_REVISION_TARGET",
        "GUARDAD_GATEWAY_REMOTE_TIMEOUT_S",
    }
)
TARGET_ENV = {
    "GUARDAD_GATEWAY_LOGIC_TARGET": "logic",
    "GUARDAD_GATEWAY_PERCEPTION_TARGET": "perception",
    "GUARDAD_GATEWAY_REVISION_TARGET": "revision",
}

# Read outside the settings classes (services/perception/models.py: the model cache).
PLAIN_ENV = frozenset({"GUARDAD_MODELS_DIR"})


def env_names(cls: type[BaseSettings]) -> set[str]:
    """The environment variables a settings class reads: prefix + field name, or the alias; nested models with
    the class's ``env_nested_delimiter``."""
    config = cls.model_config
    prefix = str(config.get("env_prefix", ""))
    delimiter = config.get("env_nested_delimiter")
    names: set[str] = set()
    for name, field in cls.model_fields.items():
        alias = field.validation_alias if isinstance(field.validation_alias, str) else field.alias
        top = alias if alias else f"{prefix}{name}"
        names.add(top.upper())
        annotation = field.annotation
        if delimiter and isinstance(annotation, type) and hasattr(annotation, "model_fields"):
            names.update(f"{top}{delimiter}{sub}".upper() for sub in annotation.model_fields)
    return names


def gateway_has_remote_settings() -> bool:
    return REMOTE_GATEWAY_ENV <= env_names(GatewaySettings)


def known_env(service: str) -> set[str]:
    """Every environment name the ``service`` process understands."""
    names = set(PLAIN_ENV)
    for cls in SERVICE_SETTINGS[service]:
        names |= env_names(cls)
    if service == "gateway":
        names |= REMOTE_GATEWAY_ENV  # real settings once remote mode lands; see test_remote_env_names
    return names


_INTERPOLATION = re.compile(r"\$\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?::?[-?](?P<default>[^}]*))?\}")


def interpolated_names(value: str) -> list[str]:
    return [m.group("name") for m in _INTERPOLATION.finditer(value)]


def resolve_defaults(value: str) -> str:
    """A compose value as it is with an empty shell environment: ``${X:-d}`` → ``d``, ``${X}`` → ``''``."""
    return _INTERPOLATION.sub(lambda m: m.group("default") or "", value)


def validate_env(service: str, env: dict[str, str], monkeypatch: Any) -> None:
    """Load every settings class of ``service`` from exactly ``env`` (the process environment cleared of other
    GUARDAD_* names): invalid values raise pydantic's ValidationError."""
    import os

    for name in list(os.environ):
        if name.upper().startswith("GUARDAD_"):
            monkeypatch.delenv(name)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    for cls in SERVICE_SETTINGS[service]:
        cls()


@cache
def health_routes() -> dict[str, frozenset[str]]:
    """The GET routes of each service's REST app, built with in-process cores (no model, no Redis), on the
    default settings: a test that set a manifest's GUARDAD_* environment may be the first to ask."""
    saved = {name: os.environ.pop(name) for name in list(os.environ) if name.startswith("GUARDAD_")}
    try:
        return asyncio.run(_build_routes())
    finally:
        os.environ.update(saved)


async def _build_routes() -> dict[str, frozenset[str]]:
    from services.gateway import app as gateway_app
    from services.gateway import rest as gateway_rest
    from services.logic import rest as logic_rest
    from services.logic.core import LogicCore
    from services.perception import PerceptionCore
    from services.perception import rest as perception_rest
    from services.revision import rest as revision_rest
    from services.revision.core import RevisionCore

    server = ServerSettings()
    routes: dict[str, frozenset[str]] = {}

    def paths(app: Any) -> frozenset[str]:
        return frozenset(r.path for r in app.routes if "GET" in (getattr(r, "methods", None) or ()))

    # build_gateway (remote mode) composes in-process cores when no *_target is set; build_embedded came before.
    build = getattr(gateway_app, "build_gateway", None) or gateway_app.build_embedded
    gateway = await build(GatewaySettings(perception=False, auth_disabled=True))
    try:
        routes["gateway"] = paths(gateway_rest.create_app(server, gateway))
    finally:
        await gateway.close()
    logic = LogicCore.from_settings(LogicSettings())
    try:
        routes["logic"] = paths(logic_rest.create_app(server, logic))
    finally:
        await logic.close()
    perception = PerceptionCore(PerceptionSettings())
    try:
        routes["perception"] = paths(perception_rest.create_app(server, perception))
    finally:
        await perception.close()
    revision = RevisionCore.from_settings(RevisionSettings())
    try:
        routes["revision"] = paths(revision_rest.create_app(server, revision))
    finally:
        await revision.close()
    return routes


def load_yaml(path: Path) -> Any:
    with path.open(encoding="utf-8") as f:
        return yaml.safe_load(f)


def load_compose() -> dict[str, Any]:
    data = load_yaml(COMPOSE_FILE)
    assert isinstance(data, dict)
    return data


def compose_env(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):  # the KEY=VALUE form
        env = dict(item.split("=", 1) if "=" in item else (item, "") for item in env)
    return {str(k): "" if v is None else str(v) for k, v in env.items()}


def k8s_documents() -> Iterator[tuple[Path, dict[str, Any]]]:
    """Every document of every manifest under deploy/k8s (the kustomization itself excluded)."""
    for path in sorted(K8S.rglob("*.yaml")):
        if path.name == "kustomization.yaml":
            continue
        with path.open(encoding="utf-8") as f:
            for doc in yaml.safe_load_all(f):
                if doc is not None:
                    yield path, doc


def split_target(target: str) -> tuple[str, int]:
    host, _, port = target.removeprefix("dns:///").rpartition(":")
    assert host and port.isdigit(), f"{target!r} is not host:port"
    return host, int(port)
