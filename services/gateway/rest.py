"""The gateway's REST transport: converts JSON to domain types, calls the core, converts back."""

from __future__ import annotations

from fastapi import FastAPI, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from services.core.domain import Decision, Step
from services.core.errors import NotReady
from services.core.rest import BodySizeLimit, install_error_handlers
from services.core.settings import ServerSettings
from services.gateway.core import GatewayCore


def create_app(settings: ServerSettings, core: GatewayCore) -> FastAPI:
    app = FastAPI(title="GuardAD", version="0.1.0", description="Safety guard for driving MLLMs.")
    install_error_handlers(app)

    @app.get("/health/live")
    async def live() -> dict[str, str]:
        return {"status": "live"}

    @app.get("/health/ready")
    async def ready() -> dict[str, str]:
        if not await core.ready():
            raise NotReady("the session store is unreachable")
        return {"status": "ready"}

    @app.get("/metrics")
    async def metrics() -> Response:
        return Response(generate_latest(core.logic.metrics.registry), media_type=CONTENT_TYPE_LATEST)

    @app.post("/v1/guard/check", response_model=Decision)
    async def check(step: Step) -> Decision:
        return await core.check(step)

    @app.post("/v1/sessions/{session_id}:reset")
    async def reset(session_id: str) -> dict[str, bool]:
        return {"reset": await core.reset(session_id)}

    app.add_middleware(BodySizeLimit, limit=settings.max_body_bytes)
    return app
