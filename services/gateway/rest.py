"""The gateway's REST transport: converts JSON to domain types, calls the core, converts back."""

from __future__ import annotations

from typing import Annotated

from fastapi import FastAPI, Header, Path, Response
from fastapi.routing import APIRoute

from services.core.domain import RuleSetInfo, RulesReloaded
from services.core.health import DependencyCheck
from services.core.rest import (
    add_docs_routes,
    add_health_routes,
    add_metrics_route,
    error_responses,
    install_error_handlers,
    model_response,
    register_session_id_convertor,
)
from services.core.settings import ServerSettings
from services.core.workers import reload_every_worker
from services.gateway.core import GatewayCore
from services.gateway.inspector_rest import add_inspector_routes
from services.gateway.rest_edge import GatewayEdge
from services.gateway.rest_hot import PATH, HotCheck
from services.gateway.schema import BatchRequest, BatchResponse, CheckRequest, CheckResponse

Authorization = Annotated[str | None, Header(description="Bearer <API key>")]
SessionId = Annotated[str, Path(min_length=1, max_length=256, description="the session to forget")]

# What each route may answer besides 200 (every error body is ``{"error": ..., "detail": ...}``); a body over
# the size limit is a 413 anywhere.
_AUTH = (400, 401, 403, 413)
CHECK_ERRORS = error_responses(*_AUTH, 404, 409, 429, 503, 504)
BATCH_ERRORS = error_responses(*_AUTH, 429)
RESET_ERRORS = error_responses(*_AUTH, 503)
RULES_ERRORS = error_responses(401, 403, 503)
RELOAD_ERRORS = error_responses(400, 401, 403, 413, 503)


def create_app(settings: ServerSettings, core: GatewayCore, *, hot_route: bool = True) -> FastAPI:
    """The gateway's REST app. ``hot_route=False`` leaves ``POST /v1/guard/check`` to FastAPI's route alone
    (the tests compare the two answers)."""
    register_session_id_convertor()  # before any route path that uses it is compiled
    app = FastAPI(
        title="GuardAD",
        version="0.1.0",
        description="Safety guard for autonomous-driving MLLMs: a step in, a safe action out.",
        docs_url=None,  # add_docs_routes: Swagger UI served from this process
        redoc_url=None,
    )
    install_error_handlers(app)
    add_docs_routes(app)
    dependencies = DependencyCheck(core.dependencies, core.metrics.dependency_up)
    add_health_routes(
        app, core.ready, "a part of the guard is not ready (the model, or the logic service)", dependencies
    )
    add_metrics_route(app, core.metrics.registry, dependencies.refresh)

    # The hot route answers well-formed requests before FastAPI (services.gateway.rest_edge); this one
    # documents the operation and answers the rest (malformed bodies, other content types).
    @app.post(PATH, response_model=CheckResponse, responses=CHECK_ERRORS)
    async def check(request: CheckRequest, authorization: Authorization = None) -> Response:
        tenant = core.authenticate(authorization)
        return model_response(await core.check(tenant, request.as_input(core.settings.max_frame_b64_bytes)))

    @app.post("/v1/guard/check:batch", response_model=BatchResponse, responses=BATCH_ERRORS)
    async def check_batch(request: BatchRequest, authorization: Authorization = None) -> Response:
        tenant = core.authenticate(authorization)
        limit = core.settings.max_frame_b64_bytes
        results = await core.check_batch(tenant, [r.as_input(limit) for r in request.steps], transport="rest")
        return model_response(BatchResponse(results=results))

    @app.post("/v1/sessions/{session_id:session_id}:reset", responses=RESET_ERRORS)
    async def reset(session_id: SessionId, authorization: Authorization = None) -> dict[str, bool]:
        tenant = core.authenticate(authorization)
        return {"reset": await core.reset(tenant, session_id)}

    @app.get("/v1/rules", response_model=RuleSetInfo, responses=RULES_ERRORS)
    async def rules(authorization: Authorization = None) -> Response:
        """The rule set the caller's steps are decided on: its tenant's own, or the default."""
        tenant = core.authenticate(authorization)
        return model_response(await core.rules(tenant))

    @app.post("/v1/rules:reload", response_model=RulesReloaded, responses=RELOAD_ERRORS)
    async def reload_rules(authorization: Authorization = None) -> Response:
        """Read every rule file again (admin key): the default and each tenant's; the new rules replace the old
        only if every file is valid (else 400 with the first bad file's file:line:col error, and the old rules
        stay). With several workers, the worker that took the request reloads first; only if the files are
        valid does it have every worker reload (SIGHUP through the supervisor; each validates the files again),
        so the answer is this worker's new rules. In remote mode the call is forwarded to the logic service
        (one logic process: the one the call reaches) and its answer returned."""
        core.authorize_admin(authorization)
        info = await core.reload_rules()
        if settings.workers > 1 and core.rules_here:
            reload_every_worker()
        return model_response(info)

    add_inspector_routes(app, core)
    documented = next(r for r in app.routes if isinstance(r, APIRoute) and r.path == PATH)
    app.add_middleware(
        GatewayEdge,
        metrics=core.metrics,
        limit=settings.max_body_bytes,
        hot=HotCheck(core) if hot_route else None,
        hot_route=documented,
    )
    return app
