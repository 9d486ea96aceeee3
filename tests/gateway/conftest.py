"""A gateway over the real logic core (memory store), two tenants with API keys, no model endpoint; a fake
OpenAI-compatible model endpoint, and the logic and revision services as real gRPC servers on free ports."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Any

import pytest

from services.core.domain import Action
from services.core.settings import ServerSettings
from services.gateway.core import GatewayCore
from services.gateway.metrics import GatewayMetrics
from services.gateway.rest import create_app
from services.gateway.settings import GatewaySettings
from services.logic.core import LogicCore
from services.logic.engine import SafetyLogic
from services.logic.grpc_service import create_grpc_server as logic_grpc_server
from services.logic.metrics import LogicMetrics
from services.logic.settings import LogicSettings
from services.logic.store import MemoryWindowStore
from services.revision.core import RevisionCore
from services.revision.grpc_service import create_grpc_server as revision_grpc_server
from services.revision.settings import RevisionSettings
from tests.asgi import asgi_post, free_port, serving
from tests.revision.fake_openai import FakeOpenAI

__all__ = ["asgi_post", "free_port", "serving"]  # re-exported: the gateway tests import them from here

KEYS = {"acme": "key-acme", "rival": "key-rival"}
LOGIC = SafetyLogic.from_settings(LogicSettings(max_entities=8))
SAFE = Action(lateral="straight", longitudinal="decelerate").index  # what the fake model answers


def make_core(**settings: Any) -> GatewayCore:
    metrics = GatewayMetrics()
    logic = LogicCore(LOGIC, MemoryWindowStore(), metrics=LogicMetrics(metrics.registry))
    gateway_settings = GatewaySettings(api_keys="key-acme=acme,key-rival=rival", **settings)
    return GatewayCore(logic, settings=gateway_settings, metrics=metrics)


def auth(tenant: str) -> dict[str, str]:
    return {"authorization": f"Bearer {KEYS[tenant]}"}


@pytest.fixture
async def live_server() -> AsyncIterator[str]:
    """A real uvicorn serving the gateway on a free port; yields its base URL."""
    async with serving(create_app(ServerSettings(), make_core())) as url:
        yield url


@pytest.fixture
async def remote_parts(fake_openai: FakeOpenAI) -> AsyncIterator[tuple[str, str]]:
    """A real logic service (memory windows) and a real revision service (the fake model answering SAFE, its
    requests under the id "remote") on free ports: (logic target, revision target)."""
    logic = LogicCore.from_settings(LogicSettings())
    revision = RevisionCore.from_settings(
        RevisionSettings(model_url=fake_openai.base_url(f"act{SAFE}", "remote"), request_timeout_s=2.0)
    )
    logic_server, logic_port = logic_grpc_server(logic, "127.0.0.1:0")
    revision_server, revision_port = revision_grpc_server(revision, "127.0.0.1:0")
    await logic_server.start()
    await revision_server.start()
    try:
        yield f"127.0.0.1:{logic_port}", f"127.0.0.1:{revision_port}"
    finally:
        await revision_server.stop(0)
        await logic_server.stop(0)
        await logic.close()
        await revision.close()
