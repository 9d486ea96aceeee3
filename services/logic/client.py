"""The logic-state service over gRPC, behind the same calls as :class:`~services.logic.core.LogicCore`.

Used by the gateway in remote mode. Every call has a timeout; an unreachable service raises NotReady, and
the service's own errors come back as the same taxonomy (:mod:`services.core.remote`). The gateway revises
between ``Update`` and a ``Commit`` of the final decision, as it does in process.
"""

from __future__ import annotations

import grpc
import grpc.aio

from services.core import tracing
from services.core.domain import Decision, RuleSetInfo, Step
from services.core.errors import Conflict
from services.core.remote import call_with_retry, remote_error, serving
from services.core.service_auth import client_interceptors
from services.core.tls import ClientTls, aio_channel
from services.core.wire import rules_from_proto
from services.logic.convert import decision_to_proto, step_to_proto, update_response_from_proto
from services.logic.core import LogicResult
from services.proto_gen.guardad.v1 import logic_pb2, logic_pb2_grpc, types_pb2

SERVICE_NAME = logic_pb2.DESCRIPTOR.services_by_name["Logic"].full_name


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

    async def rules(self) -> RuleSetInfo:
        """The rule set the logic service decides with."""
        try:
            response = await self._stub.GetRules(types_pb2.GetRulesRequest(), timeout=self.timeout_s)
        except grpc.aio.AioRpcError as exc:
            raise remote_error(exc, "logic") from None
        return rules_from_proto(response)

    async def reload_rules(self) -> RuleSetInfo:
        # A remote logic service may run many replicas, and a call reaches one: each process reloads itself.
        raise Conflict(
            "the rules live in the logic service (GUARDAD_GATEWAY_LOGIC_TARGET): reload them there, with SIGHUP "
            "to every logic process (or a rollout)"
        )

    async def dependencies(self) -> dict[str, bool]:
        """The logic service (its own /health/deps says how its store is)."""
        return {"logic": await self.ready()}

    async def close(self) -> None:
        await self._channel.close()
