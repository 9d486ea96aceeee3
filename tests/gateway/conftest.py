"""A gateway over the real logic core (memory store), two tenants with API keys, no model endpoint; a fake
OpenAI-compatible model endpoint, and the logic and revision services as real gRPC servers on free ports."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest
import uvicorn
from starlette.types import Message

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
from tests.revision.fake_openai import FakeOpenAI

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


async def asgi_post(
    app: Any,
    chunks: list[bytes],
    headers: list[tuple[bytes, bytes]],
    on_send: Callable[[Message], None] | None = None,
) -> list[Message]:
    """One POST /v1/guard/check through the ASGI app with its body in ``chunks`` (chunked unless ``headers``
    give a content-length); the messages it sent, each passed to ``on_send`` first, as it is sent."""
    pending = [
        {"type": "http.request", "body": c, "more_body": i < len(chunks) - 1} for i, c in enumerate(chunks)
    ]
    sent: list[Message] = []

    async def receive() -> Message:
        return pending.pop(0) if pending else {"type": "http.disconnect"}

    async def send(message: Message) -> None:
        if on_send is not None:
            on_send(message)
        sent.append(message)

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/v1/guard/check",
        "raw_path": b"/v1/guard/check",
        "root_path": "",
        "query_string": b"",
        "headers": headers,
        "client": ("127.0.0.1", 1),
        "server": ("guard", 80),
    }
    await app(scope, receive, send)
    return sent
