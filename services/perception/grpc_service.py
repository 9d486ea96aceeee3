"""The perception service's gRPC transport: frame bytes to the core, results back as ``guardad.v1`` messages.

Errors are not handled here: the core raises the :mod:`services.core.errors` taxonomy (InvalidInput for a
corrupt or unsupported frame, TooLarge over the byte, pixel or batch limits, NotReady before the model is
loaded) and the shared :class:`~services.core.grpc_errors.ErrorInterceptor` maps it to status codes. The
health service answers SERVING only once the detector's model is loaded.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import grpc.aio

from services.core.grpc_errors import build_grpc_server
from services.proto_gen.guardad.v1 import perception_pb2, perception_pb2_grpc

from .convert import result_to_proto
from .core import PerceptionCore

SERVICE_NAME = perception_pb2.DESCRIPTOR.services_by_name["Perception"].full_name

if TYPE_CHECKING:
    from services.core.grpc_errors import Context


class PerceptionServicer(perception_pb2_grpc.PerceptionServicer):
    def __init__(self, core: PerceptionCore) -> None:
        self.core = core

    async def Detect(
        self, request: perception_pb2.DetectRequest, context: Context
    ) -> perception_pb2.DetectResponse:
        return result_to_proto(await self.core.detect(request.image))

    async def DetectBatch(
        self, request: perception_pb2.DetectBatchRequest, context: Context
    ) -> perception_pb2.DetectBatchResponse:
        results = await self.core.detect_batch([frame.image for frame in request.frames])
        return perception_pb2.DetectBatchResponse(results=[result_to_proto(r) for r in results])


def create_grpc_server(
    core: PerceptionCore,
    address: str,
    credentials: grpc.ServerCredentials | None = None,
    *,
    service_token: str | None = None,
) -> tuple[grpc.aio.Server, int]:
    """The Perception gRPC server (health, reflection) bound to ``address`` (over TLS with
    ``credentials``; with ``service_token``, for the gateway only), not started, and its port."""

    def register(server: grpc.aio.Server) -> None:
        perception_pb2_grpc.add_PerceptionServicer_to_server(PerceptionServicer(core), server)

    async def ready() -> bool:
        return core.ready

    return build_grpc_server(
        address, register, [SERVICE_NAME], ready, credentials=credentials, service_token=service_token
    )
