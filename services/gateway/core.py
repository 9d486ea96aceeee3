"""The guard's orchestration of one decision step: the logic-state service decides (revising conservatively
when the action violates Zhat_t) and the gateway adds the end-to-end latency. The revision service and the
remote transports plug into the same flow."""

from __future__ import annotations

import time

from services.core.domain import Decision, Step
from services.logic.core import LogicCore

DEFAULT_TENANT = "default"


class GatewayCore:
    """check / reset / ready, over a logic core (in process here; remote clients implement the same calls)."""

    def __init__(self, logic: LogicCore) -> None:
        self.logic = logic

    async def check(self, step: Step, *, tenant: str = DEFAULT_TENANT, order: int | None = None) -> Decision:
        started = time.perf_counter()
        result = await self.logic.update(tenant, step, order=order)
        decision = result.decision
        if result.replayed:
            return decision
        latency = dict(decision.latency_ms)
        latency["total"] = round((time.perf_counter() - started) * 1000.0, 3)
        return decision.model_copy(update={"latency_ms": latency})

    async def reset(self, session_id: str, *, tenant: str = DEFAULT_TENANT) -> bool:
        return await self.logic.reset(tenant, session_id)

    async def ready(self) -> bool:
        return await self.logic.ready()

    async def close(self) -> None:
        await self.logic.close()
