"""A gateway over the real logic core (memory store), two tenants with API keys, no model endpoint."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator
from typing import Any

import pytest
import uvicorn

from services.core.settings import ServerSettings
from services.gateway.core import GatewayCore
from services.gateway.metrics import GatewayMetrics
from services.gateway.rest import create_app
from services.gateway.settings import GatewaySettings
from services.logic.core import LogicCore
from services.logic.engine import SafetyLogic
from services.logic.metrics import LogicMetrics
from services.logic.settings import LogicSettings
from services.logic.store import MemoryWindowStore

KEYS = {"acme": "key-acme", "rival": "key-rival"}
LOGIC = SafetyLogic.from_settings(LogicSettings(max_entities=8))


def make_core(**settings: Any) -> GatewayCore:
    metrics = GatewayMetrics()
    logic = LogicCore(LOGIC, MemoryWindowStore(), metrics=LogicMetrics(metrics.registry))
    gateway_settings = GatewaySettings(api_keys="key-acme=acme,key-rival=rival", **settings)
    return GatewayCore(logic, settings=gateway_settings, metrics=metrics)


def auth(tenant: str) -> dict[str, str]:
    return {"authorization": f"Bearer {KEYS[tenant]}"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
async def live_server() -> AsyncIterator[str]:
    """A real uvicorn serving the gateway on a free port; yields its base URL."""
    port = free_port()
    app = create_app(ServerSettings(), make_core())
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    task = asyncio.create_task(server.serve())
    for _ in range(200):
        if server.started:
            break
        await asyncio.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        await task
