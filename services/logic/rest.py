"""The logic-state service's REST transport: the JSON twin of the ``guardad.v1.Logic`` gRPC service."""

from __future__ import annotations

from typing import Annotated

from fastapi import FastAPI, Path, Query
from pydantic import BaseModel

from services.core.domain import Decision, RuleSetInfo, RulesReloaded, Step
from services.core.errors import InvalidInput
from services.core.health import DependencyCheck, dependency_up_gauge
from services.core.rest import (
    BodySizeLimit,
    add_docs_routes,
    add_health_routes,
    add_metrics_route,
    install_error_handlers,
)
from services.core.service_auth import require_service_token
from services.core.settings import ServerSettings
from services.core.tracing import TraceContext
from services.core.workers import reload_every_worker
from services.logic.convert import MAX_ORDER
from services.logic.core import LogicCore

Tenant = Annotated[str, Path(min_length=1, max_length=256)]
SessionId = Annotated[str, Path(min_length=1, max_length=256)]


class UpdateResponse(BaseModel):
    decision: Decision
    replayed: bool
    """An identical retry: the stored decision was returned again."""
    degraded: bool
    """The store was unreachable: decided without history, conservatively."""


class ResetResponse(BaseModel):
    reset: bool
    """True if the session had a window."""


class WindowEntryOut(BaseModel):
    seq: int
    timestamp: float
    z: tuple[str, ...]
    active: tuple[str, ...]
    tracks: tuple[str, ...]
    decision: Decision


class WindowResponse(BaseModel):
    entries: list[WindowEntryOut]


def create_app(settings: ServerSettings, core: LogicCore) -> FastAPI:
    app = FastAPI(
        title="GuardAD logic",
        version="0.1.0",
        description="Per-session safety logic.",
        docs_url=None,
        redoc_url=None,
    )
    install_error_handlers(app)
    add_docs_routes(app)

    # The gauge is registered here, by the logic service's own app: embedded in a gateway, the logic's
    # metrics share the gateway's registry, where the gateway reports its dependencies (the logic's included).
    dependencies = DependencyCheck(core.dependencies, dependency_up_gauge(core.metrics.registry))
    add_health_routes(app, core.ready, "the rules are not loaded", dependencies)
    add_metrics_route(app, core.metrics.registry, dependencies.refresh)

    @app.get("/v1/logic/rules")
    async def rules() -> RuleSetInfo:
        """The default rule set in force: of every tenant without one of its own."""
        return await core.rules()

    @app.get("/v1/logic/{tenant}/rules")
    async def tenant_rules(tenant: Tenant) -> RuleSetInfo:
        """The rule set ``tenant``'s steps are decided on: its own (GUARDAD_LOGIC_TENANT_RULES) or the default."""
        return await core.rules(tenant)

    @app.post("/v1/logic/rules:reload")
    async def reload_rules() -> RulesReloaded:
        """Read every rule file again, as SIGHUP does: put in force only if all are valid (else 400 with the
        first bad file's file:line:col error, and the old rules stay); then every worker of this process
        reloads too. The answer is this worker's new rules."""
        info = await core.reload_rules()
        reload_every_worker()  # a no-op in a single-process server
        return info

    @app.post("/v1/logic/{tenant}/sessions/{session_id}/steps")
    async def update(
        tenant: Tenant,
        session_id: SessionId,
        step: Step,
        order: Annotated[int | None, Query(ge=1, le=MAX_ORDER, description="n for this step.")] = None,
    ) -> UpdateResponse:
        if step.session_id != session_id:
            raise InvalidInput(
                f"session_id in the body ({step.session_id!r}) does not match the path ({session_id!r})"
            )
        result = await core.update(tenant, step, order=order)
        return UpdateResponse(decision=result.decision, replayed=result.replayed, degraded=result.degraded)

    @app.post("/v1/logic/{tenant}/sessions/{session_id}:reset")
    async def reset(tenant: Tenant, session_id: SessionId) -> ResetResponse:
        return ResetResponse(reset=await core.reset(tenant, session_id))

    @app.get("/v1/logic/{tenant}/sessions/{session_id}/window")
    async def window(tenant: Tenant, session_id: SessionId) -> WindowResponse:
        entries = await core.window(tenant, session_id)
        return WindowResponse(
            entries=[
                WindowEntryOut(
                    seq=e.seq,
                    timestamp=e.timestamp,
                    z=e.z,
                    active=e.active,
                    tracks=e.tracks,
                    decision=e.decision,
                )
                for e in entries
            ]
        )

    app.add_middleware(BodySizeLimit, limit=settings.max_body_bytes)
    require_service_token(app, settings)
    app.add_middleware(TraceContext)  # outermost: the request's span covers the rest
    return app
