"""The gateway's REST transport: converts JSON to domain types, calls the core, converts back."""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import FastAPI, Header, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.core.rest import BodySizeLimit, add_health_routes, install_error_handlers
from services.core.settings import ServerSettings
from services.gateway.core import GatewayCore
from services.gateway.metrics import GatewayMetrics
from services.gateway.schema import BatchRequest, BatchResponse, CheckRequest, CheckResponse

Authorization = Annotated[str | None, Header(description="Bearer <API key>")]


def create_app(settings: ServerSettings, core: GatewayCore) -> FastAPI:
    app = FastAPI(
        title="GuardAD",
        version="0.1.0",
        description="Safety guard for autonomous-driving MLLMs: a step in, a safe action out.",
    )
    install_error_handlers(app)
    add_health_routes(app, core.ready, "a part of the guard is not ready (session store, model or service)")

    @app.get("/metrics", include_in_schema=False)
    async def metrics() -> Response:
        return Response(generate_latest(core.metrics.registry), media_type=CONTENT_TYPE_LATEST)

    @app.post("/v1/guard/check", response_model=CheckResponse)
    async def check(request: CheckRequest, authorization: Authorization = None) -> CheckResponse:
        tenant = core.authenticate(authorization)
        return await core.check(tenant, request.as_input(core.settings.max_frame_b64_bytes))

    @app.post("/v1/guard/check:batch", response_model=BatchResponse)
    async def check_batch(request: BatchRequest, authorization: Authorization = None) -> BatchResponse:
        tenant = core.authenticate(authorization)
        limit = core.settings.max_frame_b64_bytes
        return BatchResponse(
            results=await core.check_batch(tenant, [r.as_input(limit) for r in request.steps])
        )

    @app.post("/v1/sessions/{session_id}:reset")
    async def reset(session_id: str, authorization: Authorization = None) -> dict[str, bool]:
        tenant = core.authenticate(authorization)
        return {"reset": await core.reset(tenant, session_id)}

    app.add_middleware(BodySizeLimit, limit=settings.max_body_bytes)
    app.add_middleware(RequestMetrics, metrics=core.metrics)
    return app


class RequestMetrics:
    """Latency of every HTTP request by route template and status (outermost, so 413s are counted too)."""

    def __init__(self, app: ASGIApp, metrics: GatewayMetrics) -> None:
        self.app, self.metrics = app, metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def record(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, record)
        finally:
            route = scope.get("route")
            path = getattr(route, "path", None) or "unmatched"
            self.metrics.requests.labels("rest", path, str(status)).observe(time.perf_counter() - started)
            if status >= 400:
                self.metrics.errors.labels(str(status)).inc()
