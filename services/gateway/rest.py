"""The gateway's REST transport: converts JSON to domain types, calls the core, converts back."""

from __future__ import annotations

from fastapi import FastAPI, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from services.core.domain import Decision, Step
from services.core.rest import BodySizeLimit, add_health_routes, install_error_handlers
from services.core.settings import ServerSettings
from services.gateway.core import GatewayCore


def create_app(settings: ServerSettings, core: GatewayCore) -> FastAPI:
    app = FastAPI(title="GuardAD", version="0.1.0", description="Safety guard for driving MLLMs.")
    install_error_handlers(app)

    add_health_routes(app, core.ready, "the session store is unreachable")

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
