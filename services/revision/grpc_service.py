"""The revision service's gRPC transport: converts ``guardad.v1`` messages, calls the core, converts back.

Errors are not handled here: the core and the converters raise the :mod:`services.core.errors` taxonomy and the
shared :class:`~services.core.grpc_errors.ErrorInterceptor` maps it to status codes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import grpc.aio

from services.core.grpc_errors import build_grpc_server
from services.proto_gen.guardad.v1 import revision_pb2, revision_pb2_grpc
from services.revision.convert import revise_request_from_proto, revise_result_to_proto
from services.revision.core import RevisionCore

SERVICE_NAME = revision_pb2.DESCRIPTOR.services_by_name["Revision"].full_name

if TYPE_CHECKING:
    from services.core.grpc_errors import Context


class RevisionServicer(revision_pb2_grpc.RevisionServicer):
    def __init__(self, core: RevisionCore) -> None:
        self.core = core

    async def Revise(
        self, request: revision_pb2.ReviseRequest, context: Context
    ) -> revision_pb2.ReviseResponse:
        result = await self.core.revise(revise_request_from_proto(request))
        return revise_result_to_proto(result)


def create_grpc_server(
    core: RevisionCore,
    address: str,
    credentials: grpc.ServerCredentials | None = None,
    *,
    service_token: str | None = None,
) -> tuple[grpc.aio.Server, int]:
    """The Revision gRPC server (with health and reflection) bound to ``address`` (over TLS with
    ``credentials``; with ``service_token``, for the gateway only), not started, and its port."""

    def register(server: grpc.aio.Server) -> None:
        revision_pb2_grpc.add_RevisionServicer_to_server(RevisionServicer(core), server)

    return build_grpc_server(
        address, register, [SERVICE_NAME], core.ready, credentials=credentials, service_token=service_token
    )
