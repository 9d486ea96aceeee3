"""The logic-state service's gRPC transport: converts ``guardad.v1`` messages, calls the core, converts back.

Errors are not handled here: the core raises the :mod:`services.core.errors` taxonomy and the shared
:class:`~services.core.grpc_errors.ErrorInterceptor` maps it to status codes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import grpc.aio

from services.core.errors import InvalidInput
from services.core.grpc_errors import build_grpc_server
from services.core.wire import rules_to_proto
from services.core.workers import reload_every_worker
from services.logic.convert import (
    decision_from_proto,
    order_from_proto,
    reloaded_to_proto,
    step_from_proto,
    update_response_to_proto,
    window_entry_to_proto,
)
from services.logic.core import LogicCore
from services.proto_gen.guardad.v1 import logic_pb2, logic_pb2_grpc, types_pb2

SERVICE_NAME = logic_pb2.DESCRIPTOR.services_by_name["Logic"].full_name

if TYPE_CHECKING:
    from services.core.grpc_errors import Context


def _required(value: str, field: str) -> str:
    if not value:
        raise InvalidInput.field(field, "is required")
    return value


class LogicServicer(logic_pb2_grpc.LogicServicer):
    def __init__(self, core: LogicCore) -> None:
        self.core = core

    async def Update(self, request: logic_pb2.UpdateRequest, context: Context) -> logic_pb2.UpdateResponse:
        tenant = _required(request.tenant, "tenant")
        if not request.HasField("step"):
            raise InvalidInput.field("step", "is required")
        result = await self.core.update(
            tenant, step_from_proto(request.step), order=order_from_proto(request)
        )
        return update_response_to_proto(result)

    async def Resubmit(self, request: logic_pb2.UpdateRequest, context: Context) -> logic_pb2.UpdateResponse:
        tenant = _required(request.tenant, "tenant")
        if not request.HasField("step"):
            raise InvalidInput.field("step", "is required")
        return update_response_to_proto(await self.core.resubmit(tenant, step_from_proto(request.step)))

    async def Commit(self, request: logic_pb2.CommitRequest, context: Context) -> logic_pb2.CommitResponse:
        tenant, session = _required(request.tenant, "tenant"), _required(request.session_id, "session_id")
        if not request.HasField("decision"):
            raise InvalidInput.field("decision", "is required")
        await self.core.commit(tenant, session, request.seq, decision_from_proto(request.decision))
        return logic_pb2.CommitResponse()

    async def Reset(self, request: logic_pb2.ResetRequest, context: Context) -> logic_pb2.ResetResponse:
        tenant, session = _required(request.tenant, "tenant"), _required(request.session_id, "session_id")
        return logic_pb2.ResetResponse(reset=await self.core.reset(tenant, session))

    async def GetWindow(
        self, request: logic_pb2.GetWindowRequest, context: Context
    ) -> logic_pb2.GetWindowResponse:
        tenant, session = _required(request.tenant, "tenant"), _required(request.session_id, "session_id")
        entries = await self.core.window(tenant, session)
        return logic_pb2.GetWindowResponse(entries=[window_entry_to_proto(e) for e in entries])

    async def GetRules(
        self, request: logic_pb2.GetTenantRulesRequest, context: Context
    ) -> types_pb2.RuleSetInfo:
        return rules_to_proto(await self.core.rules(request.tenant or None))

    async def ReloadRules(
        self, request: logic_pb2.ReloadRulesRequest, context: Context
    ) -> logic_pb2.ReloadRulesResponse:
        info = await self.core.reload_rules()
        reload_every_worker()  # this process's other workers too (a no-op in a single-process server)
        return reloaded_to_proto(info)


def create_grpc_server(
    core: LogicCore,
    address: str,
    credentials: grpc.ServerCredentials | None = None,
    *,
    service_token: str | None = None,
) -> tuple[grpc.aio.Server, int]:
    """The Logic gRPC server (with health and reflection) bound to ``address`` (over TLS with
    ``credentials``; with ``service_token``, for the gateway only), not started, and its port."""

    def register(server: grpc.aio.Server) -> None:
        logic_pb2_grpc.add_LogicServicer_to_server(LogicServicer(core), server)

    return build_grpc_server(
        address, register, [SERVICE_NAME], core.ready, credentials=credentials, service_token=service_token
    )
