"""The gateway's remote perception client against a real grpc.aio perception server on a free port: a frame
over the byte limit comes back as TooLarge (OUT_OF_RANGE with reason TOO_LARGE) and is sent once."""

from __future__ import annotations

from types import SimpleNamespace
from typing import cast

import grpc
import grpc.aio
import pytest

from services.core.errors import InvalidInput, TooLarge
from services.core.grpc_errors import build_grpc_server
from services.perception.client import GrpcPerceptionClient
from services.perception.core import Detector, PerceptionCore
from services.perception.grpc_service import SERVICE_NAME, PerceptionServicer
from services.perception.settings import PerceptionSettings
from services.proto_gen.guardad.v1 import perception_pb2_grpc
from tests.grpc_calls import Calls


async def test_a_too_large_frame_is_too_large_and_sent_once() -> None:
    # The limits are checked before the detector runs: a stand-in detector that is never called will do.
    stand_in = cast(Detector, SimpleNamespace(input_size=(32, 32)))
    core = PerceptionCore(PerceptionSettings(max_image_bytes=1024), detector=stand_in)
    calls = Calls()

    def register(server: grpc.aio.Server) -> None:
        perception_pb2_grpc.add_PerceptionServicer_to_server(PerceptionServicer(core), server)

    async def ready() -> bool:
        return True

    server, port = build_grpc_server("127.0.0.1:0", register, [SERVICE_NAME], ready, interceptors=[calls])
    await server.start()
    client = GrpcPerceptionClient(f"127.0.0.1:{port}", timeout_s=2.0)
    try:
        with pytest.raises(TooLarge, match="the image is 2048 bytes; the limit is 1024"):
            await client.detect(b"\xff\xd8" + b"\0" * 2046)
        assert calls.count["Detect"] == 1
        with pytest.raises(InvalidInput):  # small, but not an image
            await client.detect(b"not an image")
        assert calls.count["Detect"] == 2
    finally:
        await client.close()
        await server.stop(None)
        await core.close()
