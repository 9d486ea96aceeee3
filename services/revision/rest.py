"""The revision service's REST transport: the JSON twin of the ``guardad.v1.Revision`` gRPC service."""

from __future__ import annotations

from typing import Annotated

from fastapi import FastAPI
from pydantic import BaseModel, ConfigDict, Field

from services.core.domain import (
    ACTION_COUNT,
    ALL_ACTIONS_MASK,
    Action,
    DecidedAction,
    Step,
    Strategy,
    ViolatedConstraint,
)
from services.core.fallback import decided
from services.core.rest import BodySizeLimit, add_docs_routes, add_health_routes, install_error_handlers
from services.core.service_auth import require_service_token
from services.core.settings import ServerSettings
from services.core.tracing import TraceContext
from services.revision.core import RevisionCore, RevisionRequest, RevisionResult
from services.revision.settings import RevisionStrategy

Mask = Annotated[int, Field(ge=0, le=ALL_ACTIONS_MASK)]


class ReviseBody(BaseModel):
    """POST /v1/revision/revise."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    step: Step
    """The current step (query text, action text, options)."""
    base: Action | None
    """The parsed proposed action; null if it was unparseable."""
    violated: tuple[ViolatedConstraint, ...] = ()
    """The active constraints the proposed action breaks."""
    hard_allowed: Mask
    """Bitmask over the 5 x 4 action grid (index = lateral * 4 + longitudinal): what every active hard
    constraint allows."""
    soft_allowed: Mask = ALL_ACTIONS_MASK
    """Bitmask: what every active soft constraint allows."""
    observations: tuple[Step, ...] = Field(default=(), max_length=64)
    """The last k observations, oldest first."""
    strategy: RevisionStrategy | None = None
    """reprompt, conservative or constrained; the server's setting when null."""
    deadline_ms: Annotated[float, Field(gt=0, le=60_000)] | None = None
    """Deadline of this revision; the server's setting when null."""
    action_scores: (
        dict[Annotated[int, Field(ge=0, lt=ACTION_COUNT)], Annotated[float, Field(allow_inf_nan=False)]]
        | None
    ) = None
    """Action index -> score (higher is better), for constrained and the fallback."""

    def to_request(self) -> RevisionRequest:
        return RevisionRequest(
            step=self.step,
            base=self.base,
            violated=self.violated,
            hard_allowed=self.hard_allowed,
            soft_allowed=self.soft_allowed,
            observations=self.observations,
            strategy=self.strategy,
            deadline_ms=self.deadline_ms,
            action_scores=self.action_scores,
        )


class ReviseOut(BaseModel):
    model_config = ConfigDict(use_attribute_docstrings=True)

    action: DecidedAction
    """The safe action to execute."""
    strategy: Strategy
    """What produced it: reprompt, constrained, conservative, caller, or none (the proposed action was allowed)."""
    prompt: str | None
    """The revision prompt p_t."""
    revised: bool
    fallback_reason: str | None
    """Why the guaranteed-safe fallback was taken."""
    attempts: int
    """Model requests made."""
    model_text: str | None
    """The model's last answer, verbatim."""
    latency_ms: dict[str, float]
    prompt_source: str | None
    """template or llm."""
    structured_output: str | None
    """Structured-output mode of the last re-query."""

    @staticmethod
    def of(result: RevisionResult) -> ReviseOut:
        return ReviseOut(
            action=decided(result.action),
            strategy=result.strategy,
            prompt=result.prompt,
            revised=result.revised,
            fallback_reason=result.fallback_reason,
            attempts=result.attempts,
            model_text=result.model_text,
            latency_ms=result.latency_ms,
            prompt_source=result.prompt_source,
            structured_output=result.structured_output,
        )


def create_app(settings: ServerSettings, core: RevisionCore) -> FastAPI:
    app = FastAPI(
        title="GuardAD revision",
        version="0.1.0",
        description="Revision of unsafe actions.",
        docs_url=None,
        redoc_url=None,
    )
    install_error_handlers(app)
    add_docs_routes(app)
    add_health_routes(app, core.ready, "the revision service is not ready")

    @app.post("/v1/revision/revise")
    async def revise(body: ReviseBody) -> ReviseOut:
        return ReviseOut.of(await core.revise(body.to_request()))

    app.add_middleware(BodySizeLimit, limit=settings.max_body_bytes)
    require_service_token(app, settings)
    app.add_middleware(TraceContext)  # outermost: the request's span covers the rest
    return app
