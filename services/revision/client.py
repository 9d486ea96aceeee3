"""A remote revision service behind the same interface as :class:`RevisionCore` (revise / ready / close), over
gRPC, for a gateway that runs revision as its own deployment.

The guarantee survives the network: when the service cannot be reached or does not answer within the
revision's deadline (plus ``slack_ms``), the client answers the guaranteed-safe fallback itself (computed in
process, no model), with ``fallback_reason`` ``"revision_unavailable"``. A request the service rejects as
invalid or too large (the request's own fault, read from the status details by the shared decoder) raises
that error here too; it is never re-sent.
"""

from __future__ import annotations

import dataclasses
import logging

import grpc
import grpc.aio

from services.core import tracing
from services.core.error_details import error_from_rpc
from services.core.errors import InvalidInput, TooLarge
from services.core.remote import serving
from services.core.service_auth import client_interceptors
from services.core.tls import ClientTls, aio_channel
from services.proto_gen.guardad.v1 import revision_pb2_grpc
from services.revision.convert import revise_request_to_proto, revise_result_from_proto
from services.revision.core import RevisionCore, RevisionRequest, RevisionResult
from services.revision.grpc_service import SERVICE_NAME
from services.revision.settings import RevisionSettings, RevisionStrategy

log = logging.getLogger(__name__)

# A revision's own timeout is its deadline; a health check gets a fixed second.
_READY_TIMEOUT_S = 1.0


class GrpcRevisionClient:
    def __init__(
        self,
        address: str,
        *,
        settings: RevisionSettings | None = None,
        slack_ms: float = 50.0,
        tls: ClientTls | None = None,
        service_token: str | None = None,
    ) -> None:
        self.settings = settings or RevisionSettings()
        self.slack_ms = slack_ms
        # round_robin: a dns:/// target with several addresses (a headless Service) spreads the calls.
        self._channel = aio_channel(
            address, tls, [("grpc.lb_policy_name", "round_robin")], client_interceptors(service_token)
        )
        self._stub = revision_pb2_grpc.RevisionStub(self._channel)
        self._local = RevisionCore(self.settings)  # no model: the fallback only

    async def revise(self, request: RevisionRequest) -> RevisionResult:
        deadline_ms = request.deadline_ms if request.deadline_ms is not None else self.settings.deadline_ms
        message = revise_request_to_proto(dataclasses.replace(request, deadline_ms=deadline_ms))
        try:
            response = await self._stub.Revise(
                message, timeout=(deadline_ms + self.slack_ms) / 1000.0, metadata=tracing.grpc_metadata()
            )
        except grpc.aio.AioRpcError as exc:
            error = error_from_rpc(exc)
            if isinstance(error, InvalidInput | TooLarge):
                raise error from None
            log.warning("revision service unavailable (%s): answering the fallback", exc.code().name)
            return await self._fallback(request)
        return revise_result_from_proto(response)

    async def _fallback(self, request: RevisionRequest) -> RevisionResult:
        # The local core has no model: 'reprompt' ends in the settings' fallback (the closest allowed action by
        # default), 'constrained' in the best-scoring allowed one.
        strategy: RevisionStrategy = "constrained" if request.action_scores else "reprompt"
        result = await self._local.revise(dataclasses.replace(request, strategy=strategy))
        if result.strategy == "none":
            return result
        return dataclasses.replace(result, fallback_reason="revision_unavailable")

    async def ready(self) -> bool:
        return await serving(self._channel, SERVICE_NAME, _READY_TIMEOUT_S)

    async def dependencies(self) -> dict[str, bool]:
        """The revision service (without it a revision falls back to the guaranteed-safe action)."""
        return {"revision": await self.ready()}

    async def close(self) -> None:
        await self._channel.close()
        await self._local.close()
