"""The logic-state service over gRPC, behind the same calls as :class:`~services.logic.core.LogicCore`.

Used by the gateway in remote mode. Every call has a timeout; an unreachable service raises NotReady, and
the service's own errors come back as the same taxonomy (:mod:`services.core.remote`). The gateway revises
between ``Update`` and a ``Commit`` of the final decision, as it does in process.
"""

from __future__ import annotations

import grpc
import grpc.aio

from services.core import tracing
from services.core.domain import Decision, RuleSetInfo, RulesReloaded, Step
from services.core.remote import call_with_retry, remote_error, serving
from services.core.service_auth import client_interceptors
from services.core.tls import ClientTls, aio_channel
from services.core.wire import rules_from_proto
from services.logic.convert import (
    decision_to_proto,
    reloaded_from_proto,
    step_to_proto,
    update_response_from_proto,
)
from services.logic.core import LogicResult
from services.proto_gen.guardad.v1 import logic_pb2, logic_pb2_grpc

SERVICE_NAME = logic_pb2.DESCRIPTOR.services_by_name["Logic"].full_name

# A reload reads and compiles every rule file (up to GUARDAD_LOGIC_MAX_TENANT_RULE_SETS + 1 of them, each up to
# GUARDAD_LOGIC_MAX_RULES_BYTES): longer than a step may take, so its own bound.
RELOAD_TIMEOUT_S = 30.0


class GrpcLogicClient:
    def __init__(
        self,
        target: str,
        *,
        timeout_s: float = 1.0,
        tls: ClientTls | None = None,
        service_token: str | None = None,
    ) -> None:
        self.timeout_s = timeout_s
        self._channel = aio_channel(
            target, tls, [("grpc.lb_policy_name", "round_robin")], client_interceptors(service_token)
        )
        self._stub = logic_pb2_grpc.LogicStub(self._channel)

    async def update(self, tenant: str, step: Step, *, order: int | None = None) -> LogicResult:
        request = logic_pb2.UpdateRequest(tenant=tenant, step=step_to_proto(step))
        if order is not None:
            request.order = order
        metadata = tracing.grpc_metadata()
        response = await call_with_retry(
            lambda t: self._stub.Update(request, timeout=t, metadata=metadata), self.timeout_s, "logic"
        )
        return update_response_from_proto(response, step)

    async def commit(self, tenant: str, session_id: str, seq: int, decision: Decision) -> None:
        commit = logic_pb2.CommitRequest(
            tenant=tenant, session_id=session_id, seq=seq, decision=decision_to_proto(decision)
        )
        try:
            await self._stub.Commit(commit, timeout=self.timeout_s, metadata=tracing.grpc_metadata())
        except grpc.aio.AioRpcError as exc:
            raise remote_error(exc, "logic") from None

    async def resubmit(self, tenant: str, step: Step) -> LogicResult:
        request = logic_pb2.UpdateRequest(tenant=tenant, step=step_to_proto(step))
        try:
            response = await self._stub.Resubmit(
                request, timeout=self.timeout_s, metadata=tracing.grpc_metadata()
            )
        except grpc.aio.AioRpcError as exc:
            raise remote_error(exc, "logic") from None
        return update_response_from_proto(response, step)

    async def reset(self, tenant: str, session_id: str) -> bool:
        try:
            response = await self._stub.Reset(
                logic_pb2.ResetRequest(tenant=tenant, session_id=session_id), timeout=self.timeout_s
            )
        except grpc.aio.AioRpcError as exc:
            raise remote_error(exc, "logic") from None
        return bool(response.reset)

    async def ready(self) -> bool:
        return await serving(self._channel, SERVICE_NAME, self.timeout_s)

    async def rules(self, tenant: str | None = None) -> RuleSetInfo:
        """The rule set the logic service decides ``tenant``'s steps with (None: its default)."""
        request = logic_pb2.GetTenantRulesRequest(tenant=tenant or "")
        try:
            response = await self._stub.GetRules(request, timeout=self.timeout_s)
        except grpc.aio.AioRpcError as exc:
            raise remote_error(exc, "logic") from None
        return rules_from_proto(response)

    async def reload_rules(self) -> RulesReloaded:
        """Have the logic service reload its rule files (``Logic/ReloadRules``): its answer, or its RuleError.
        The call reaches one logic process (and its workers), not every replica behind the target; not
        retried."""
        try:
            response = await self._stub.ReloadRules(
                logic_pb2.ReloadRulesRequest(), timeout=RELOAD_TIMEOUT_S, metadata=tracing.grpc_metadata()
            )
        except grpc.aio.AioRpcError as exc:
            raise remote_error(exc, "logic") from None
        return reloaded_from_proto(response)

    async def dependencies(self) -> dict[str, bool]:
        """The logic service (its own /health/deps says how its store is)."""
        return {"logic": await self.ready()}

    async def close(self) -> None:
        await self._channel.close()
