"""The gateway core: one decision step end to end — perception (when the step brings a frame and no
detections), the logic-state service, and revision when the proposed action violates Zhat_t.

No transport code: the REST routes and the gRPC servicer convert, call this, and convert back. The parts are
reached through their cores' interfaces, in process here (embedded mode).
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
import uuid
from collections.abc import Sequence
from typing import TYPE_CHECKING

from services.core import tracing
from services.core.domain import Decision, Environment, RuleSetInfo, RulesReloaded, Step
from services.core.errors import GuardError, InvalidInput, TooLarge
from services.core.fallback import decided
from services.gateway.auth import ApiKeyAuth
from services.gateway.inspector import Inspector
from services.gateway.metrics import GatewayMetrics
from services.gateway.ports import LogicPort, PerceptionPort, RevisionPort
from services.gateway.ratelimit import TenantRateLimiter
from services.gateway.schema import BatchItem, CheckInput, CheckOptions, CheckResponse
from services.gateway.settings import GatewaySettings
from services.logic.core import LogicCore, Verdict
from services.revision.core import RevisionRequest

if TYPE_CHECKING:  # perception loads only where it is configured (services.gateway.app)
    from services.perception import PerceptionResult

audit_log = logging.getLogger("guardad.audit")
log = logging.getLogger(__name__)


class GatewayCore:
    """check / check_batch / reset / ready over the logic core, with optional perception and revision."""

    def __init__(
        self,
        logic: LogicPort,
        *,
        revision: RevisionPort | None = None,
        perception: PerceptionPort | None = None,
        settings: GatewaySettings | None = None,
        metrics: GatewayMetrics | None = None,
        auth: ApiKeyAuth | None = None,
        observations: int = 2,
        inspector: Inspector | None = None,
    ) -> None:
        self.logic = logic
        self.observations = observations  # k: the model's last k observations on a re-query
        self.revision = revision
        self.perception = perception
        self.settings = settings or GatewaySettings()
        self.metrics = metrics or GatewayMetrics()
        self.auth = auth or ApiKeyAuth.from_settings(self.settings)
        self.limiter = TenantRateLimiter(self.settings.rate_limit_rps, self.settings.rate_limit_burst)
        # The decision inspector (recent decisions, frames, live events); None when history_store is 'off'.
        self.inspector = (
            inspector if inspector is not None else Inspector.from_settings(self.settings, self.metrics)
        )

    def authenticate(self, authorization: str | None) -> str:
        """The tenant of a request, from its ``Authorization`` header or gRPC metadata."""
        return self.auth.tenant(authorization)

    def authorize_admin(self, authorization: str | None) -> None:
        """Let an admin key through (for the admin endpoints); raise for anything else."""
        self.auth.admin(authorization)

    @property
    def rules_here(self) -> bool:
        """Whether the rules are this process's (the logic in process), not a remote logic service's."""
        return isinstance(self.logic, LogicCore)

    async def rules(self, tenant: str) -> RuleSetInfo:
        """The rule set ``tenant``'s steps are decided on (by the logic service, in remote mode)."""
        return await self.logic.rules(tenant)

    async def reload_rules(self) -> RulesReloaded:
        """Reload every rule file, all validated before any replaces the rules in force (see
        LogicCore.reload_rules); in remote mode the logic service's (the process the call reaches)."""
        return await self.logic.reload_rules()

    async def check(self, tenant: str, request: CheckInput) -> CheckResponse:
        self.limiter.take(tenant)
        response = await self._check(tenant, request)
        # The request's span is the decision's (a batch gives each step a span of its own).
        _annotate(response)
        return response

    async def _check(self, tenant: str, request: CheckInput) -> CheckResponse:
        # The trace's id (the caller's traceparent, or the span this server started), so the decision, its
        # audit record and its spans share one id; a fresh one of the same form outside any trace.
        trace_id = tracing.trace_id() or uuid.uuid4().hex
        started = time.perf_counter()
        step = request.step
        latency: dict[str, float] = {}
        seen: PerceptionResult | None = None
        fallback: list[str] = []  # the revision's fallback reason, for the inspector
        if request.frame is not None and not step.entities:
            step, seen = await self._perceive(step, request.frame, latency)
        options = request.options
        if options.resubmit:
            with tracing.span("logic"):
                result = await self.logic.resubmit(tenant, step)
            decision = result.decision
        else:
            # One transaction order, in process and remote alike: decide and append (the logic's decision,
            # already safe), then revise, then commit the final decision over the stored one (see _commit).
            logic_started = time.perf_counter()
            with tracing.span("logic"):
                result = await self.logic.update(tenant, step, order=options.n)
            decision = result.decision
            if result.replayed:
                return _respond(decision, trace_id)
            latency["logic"] = _ms(logic_started)
            verdict = result.verdict
            if (
                self.revision is not None
                and verdict is not None
                and decision.violation
                and not result.degraded
            ):
                final = await self._revise(verdict, options, latency, fallback)
                if final != decision:
                    await self._commit(tenant, final)
                decision = final
        latency["total"] = _ms(started)
        # One copy of the decision: the response, with the gateway's stage timings merged in.
        response = _respond(decision, trace_id, {**decision.latency_ms, **latency})
        self._count(response, latency)
        if response.revised:
            self._audit(tenant, trace_id, response)
        if self.inspector is not None:  # after the decision is made; never raises
            await self.inspector.record(
                tenant,
                step,
                response,
                frame=request.frame,
                perception=seen,
                fallback_reason=fallback[0] if fallback else None,
                resubmit=options.resubmit,
            )
        return response

    async def check_batch(
        self, tenant: str, requests: Sequence[CheckInput], *, transport: str
    ) -> list[BatchItem]:
        """Each step in order (steps of one session must be in seq order); one step's error is its own
        (counted in guardad_errors_total under ``transport``, as a failed request would be)."""
        if len(requests) > self.settings.max_batch_steps:
            raise TooLarge(
                f"{len(requests)} steps in one batch; the limit is {self.settings.max_batch_steps}"
            )
        self.limiter.take(tenant, max(1, len(requests)))
        items = []
        for request in requests:
            try:
                with tracing.span("decision"):
                    response = await self._check(tenant, request)
                    _annotate(response)
                items.append(BatchItem(decision=response))
            except GuardError as exc:
                self.metrics.errors.labels(transport, exc.reason).inc()
                items.append(BatchItem(error=type(exc).__name__, status=exc.status_code, detail=exc.message))
        return items

    async def reset(self, tenant: str, session_id: str) -> bool:
        """Forget the session's window, and its history in the inspector."""
        reset = await self.logic.reset(tenant, session_id)
        if self.inspector is not None:
            await self.inspector.forget(tenant, session_id)
        return reset

    async def ready(self) -> bool:
        """Ready when this process can answer a step: the logic (its rules loaded here, or the remote logic
        service reachable) and perception, if configured, are ready. The session store is not needed (without
        it the answers are degraded) nor is revision (without it a revision falls back to the safe action):
        those are :meth:`dependencies`, so a Redis blip does not take every replica out of the load balancer."""
        if not await self.logic.ready():
            return False
        return self.perception is None or await self.perception.ready()

    async def dependencies(self) -> dict[str, bool]:
        """Each dependency of this process (the Redis of the windows, remote parts) and whether it is up."""
        parts = [p for p in (self.logic, self.revision, self.perception) if p is not None]
        states: dict[str, bool] = {}
        for part in await asyncio.gather(*(p.dependencies() for p in parts)):  # one slow part, not the sum
            states |= part
        return states

    async def close(self) -> None:
        if self.inspector is not None:
            await self.inspector.close()
        await self.logic.close()
        if self.revision is not None:
            await self.revision.close()
        if self.perception is not None:
            await self.perception.close()

    # --- stages --------------------------------------------------------------------------------------------
    async def _perceive(
        self, step: Step, image: bytes, latency: dict[str, float]
    ) -> tuple[Step, PerceptionResult]:
        if self.perception is None:
            raise InvalidInput("this gateway runs no perception: send the step's entities instead of a frame")
        started = time.perf_counter()
        with tracing.span("perception"):
            seen = await self.perception.detect(image)
        latency["perception"] = _ms(started)
        env = step.environment
        merged = Environment(
            traffic_light=env.traffic_light
            if env.traffic_light != "none"
            else seen.environment.traffic_light,
            signs=tuple(dict.fromkeys((*env.signs, *seen.environment.signs))),
        )
        return step.model_copy(update={"entities": seen.entities, "environment": merged}), seen

    async def _revise(
        self, verdict: Verdict, options: CheckOptions, latency: dict[str, float], fallback: list[str]
    ) -> Decision:
        assert self.revision is not None
        decision = verdict.decision
        base = verdict.base
        started = time.perf_counter()
        with tracing.span("revision", attributes={"guardad.strategy": options.strategy or "default"}):
            result = await self.revision.revise(
                RevisionRequest(
                    step=verdict.step,
                    base=base,
                    violated=decision.violated,
                    hard_allowed=verdict.hard_allowed,
                    soft_allowed=verdict.soft_allowed,
                    observations=verdict.observations(options.k or self.observations),
                    strategy=options.strategy,
                    deadline_ms=options.deadline_ms,
                )
            )
        latency["revision"] = _ms(started)
        if result.fallback_reason is not None:
            self.metrics.fallbacks.labels(result.fallback_reason).inc()
            fallback.append(result.fallback_reason)
        return decision.model_copy(
            update={
                "action": decided(result.action),
                "revised": base is None or result.action != base,
                "strategy": result.strategy,
                "prompt": result.prompt if result.prompt is not None else decision.prompt,
            }
        )

    async def _commit(self, tenant: str, decision: Decision) -> None:
        """Store the revised decision over the logic's, so an identical retry gets it.

        Until it is stored (the revision's deadline at most) a retry gets the logic's own decision, which is
        safe too (its fallback); so a commit that fails (the store gone, the step replaced meanwhile) leaves
        that one stored and the caller still gets the revised answer: the window keeps the step either way."""
        try:
            with tracing.span("commit"):
                await self.logic.commit(tenant, decision.session_id, decision.seq, decision)
        except GuardError as exc:
            self.metrics.commit_failures.labels(exc.reason).inc()
            log.warning(
                "session %r seq %d: the revised decision was not stored (%s: %s); a retry gets the logic's",
                decision.session_id,
                decision.seq,
                type(exc).__name__,
                exc.message,
            )

    # --- observability -------------------------------------------------------------------------------------
    def _count(self, decision: Decision, latency: dict[str, float]) -> None:
        m = self.metrics
        m.decisions.labels("violation" if decision.violation else "ok").inc()
        for v in decision.violated:
            m.violations.labels(v.constraint).inc()
        if decision.revised:
            m.revisions.labels(decision.strategy).inc()
        if decision.degraded:
            m.degraded.inc()
        for stage, ms in latency.items():
            m.stage.labels(stage).observe(ms / 1000.0)

    def _audit(self, tenant: str, trace_id: str, decision: Decision) -> None:
        """One structured record per revised decision: what was proposed, what was returned, and why."""
        base = decision.base_action
        audit_log.info(
            json.dumps(
                {
                    "event": "revised",
                    "trace_id": trace_id,
                    "tenant": tenant,
                    "session_id": decision.session_id,
                    "seq": decision.seq,
                    "base_action": None if base is None else f"{base.lateral}/{base.longitudinal}",
                    "base_action_error": decision.base_action_error,
                    "action": f"{decision.action.lateral}/{decision.action.longitudinal}",
                    "strategy": decision.strategy,
                    "violated": [
                        {"constraint": v.constraint, "probability": v.probability, "because": list(v.because)}
                        for v in decision.violated
                    ],
                    "degraded": decision.degraded,
                    "rules_version": decision.rules_version,
                    "server_version": decision.server_version,
                }
            )
        )


def _annotate(response: CheckResponse) -> None:
    """The decision's outline on the current span (with tracing on)."""
    if tracing.enabled():
        tracing.current().set_attributes(
            {
                "guardad.session_id": response.session_id,
                "guardad.seq": response.seq,
                "guardad.violation": response.violation,
                "guardad.revised": response.revised,
                "guardad.strategy": response.strategy,
                "guardad.degraded": response.degraded,
            }
        )


def _respond(decision: Decision, trace_id: str, latency_ms: dict[str, float] | None = None) -> CheckResponse:
    """The response without re-validating a decision the core built from validated parts (a hot path);
    ``latency_ms`` replaces the decision's timings."""
    fields = dict(decision)
    if latency_ms is not None:
        fields["latency_ms"] = latency_ms
    return CheckResponse.model_construct(**fields, trace_id=trace_id)


def _ms(started: float) -> float:
    return round((time.perf_counter() - started) * 1000.0, 3)
