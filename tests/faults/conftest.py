"""Helpers of the fault tests: a gateway app over chosen parts, driven in process over REST (httpx ASGI)."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import httpx

from services.core.settings import ServerSettings
from services.gateway.app import build_gateway
from services.gateway.core import GatewayCore
from services.gateway.rest import create_app
from services.gateway.settings import GatewaySettings
from services.logic.settings import LogicSettings
from services.revision.settings import RevisionSettings

KEY = "fault-key"
AUTH = {"authorization": f"Bearer {KEY}"}


def step(session: str, seq: int, *, red: bool = False, **extra: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "session_id": session,
        "seq": seq,
        "timestamp": seq * 0.1,
        "action": {"lateral": "straight", "longitudinal": "accelerate" if red else "keep"},
        "environment": {"traffic_light": "red" if red else "green"},
        "ego": {"speed": 8.0},
    }
    return body | extra


@asynccontextmanager
async def gateway(
    *,
    logic: LogicSettings | None = None,
    revision: RevisionSettings | None = None,
    **settings: Any,
) -> AsyncIterator[tuple[httpx.AsyncClient, GatewayCore]]:
    """The gateway (perception off unless a target is given; the inspector's history in memory)."""
    settings.setdefault("perception", False)
    core = await build_gateway(
        GatewaySettings(api_keys=f"{KEY}=fleet", history_store="memory", **settings),
        logic or LogicSettings(),
        revision or RevisionSettings(),
    )
    app = create_app(ServerSettings(), core)
    transport = httpx.ASGITransport(app=app)
    try:
        async with httpx.AsyncClient(transport=transport, base_url="http://guard", headers=AUTH) as client:
            yield client, core
    finally:
        await core.close()


def metric(text: str, name: str, **labels: str) -> float:
    """The value of one Prometheus sample in an exposition text (0 when absent)."""
    want = ",".join(f'{k}="{v}"' for k, v in labels.items())
    for line in text.splitlines():
        if line.startswith("#"):
            continue
        series, _, value = line.rpartition(" ")
        if series == (f"{name}{{{want}}}" if want else name):
            return float(value)
    return 0.0
