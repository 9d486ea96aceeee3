"""The perception service over gRPC, behind the calls the gateway makes (detect, ready, close)."""

from __future__ import annotations

from services.core import tracing
from services.core.remote import call_with_retry, serving
from services.core.service_auth import client_interceptors
from services.core.tls import ClientTls, aio_channel
from services.perception.convert import result_from_proto
from services.perception.core import PerceptionResult
from services.proto_gen.guardad.v1 import perception_pb2, perception_pb2_grpc

SERVICE_NAME = perception_pb2.DESCRIPTOR.services_by_name["Perception"].full_name
_MAX_MESSAGE = 64 * 1024 * 1024


class GrpcPerceptionClient:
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
            target,
            tls,
            [
                ("grpc.max_send_message_length", _MAX_MESSAGE),
                ("grpc.max_receive_message_length", _MAX_MESSAGE),
                ("grpc.lb_policy_name", "round_robin"),  # spread over every address a dns:/// target has
            ],
            client_interceptors(service_token),
        )
        self._stub = perception_pb2_grpc.PerceptionStub(self._channel)

    async def detect(self, image_bytes: bytes) -> PerceptionResult:
        request = perception_pb2.DetectRequest(image=image_bytes)
        metadata = tracing.grpc_metadata()
        response = await call_with_retry(
            lambda t: self._stub.Detect(request, timeout=t, metadata=metadata), self.timeout_s, "perception"
        )
        return result_from_proto(response)

    async def ready(self) -> bool:
        return await serving(self._channel, SERVICE_NAME, self.timeout_s)

    async def dependencies(self) -> dict[str, bool]:
        """The perception service."""
        return {"perception": await self.ready()}

    async def close(self) -> None:
        await self._channel.close()
