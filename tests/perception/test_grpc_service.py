"""The perception service's gRPC API: a real grpc.aio server on a free port and a real channel, over the real
default model."""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path

import grpc
import grpc.aio
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from PIL import Image

from services.perception import PerceptionCore, PerceptionSettings
from services.perception.centernet import CenterNetDetector
from services.perception.convert import result_from_proto
from services.perception.grpc_service import SERVICE_NAME, create_grpc_server
from services.proto_gen.guardad.v1 import perception_pb2, perception_pb2_grpc
from tests.perception.conftest import encode


@pytest.fixture(scope="module")
def bus(sample: Callable[[str], Path]) -> bytes:
    return sample("bus.jpg").read_bytes()


@pytest.fixture(scope="module")
def dog(sample: Callable[[str], Path]) -> bytes:
    """The dog photo as a 640x480 JPEG (a dashcam-sized frame)."""
    photo = Image.open(sample("dog.jpg")).convert("RGB").resize((640, 480), Image.Resampling.BILINEAR)
    return encode(np.asarray(photo), "JPEG", quality=90)


@dataclass
class Served:
    channel: grpc.aio.Channel
    stub: perception_pb2_grpc.PerceptionAsyncStub


@asynccontextmanager
async def _serve(core: PerceptionCore) -> AsyncIterator[Served]:
    server, port = create_grpc_server(core, "127.0.0.1:0")
    assert port > 0
    await server.start()
    channel = grpc.aio.insecure_channel(f"127.0.0.1:{port}")
    try:
        yield Served(channel, perception_pb2_grpc.PerceptionStub(channel))
    finally:
        await channel.close()
        await server.stop(None)
        await core.close()


@pytest.fixture
async def served(centernet: CenterNetDetector) -> AsyncIterator[Served]:
    async with _serve(PerceptionCore(PerceptionSettings(max_batch=3, workers=2), detector=centernet)) as s:
        yield s


def _frame(data: bytes) -> perception_pb2.DetectRequest:
    return perception_pb2.DetectRequest(image=data)


async def test_detect_a_real_photo(served: Served, centernet: CenterNetDetector, bus: bytes) -> None:
    response = await served.stub.Detect(_frame(bus))
    classes = sorted(e.cls for e in response.entities)
    assert classes.count("bus") == 1 and classes.count("pedestrian") >= 2
    assert (response.image_width, response.image_height) == (810, 1080)
    assert response.model == "centernet-mobilenetv3 416x320"
    assert response.environment.traffic_light == "none"
    assert set(response.timings_ms) == {"decode", "detect", "scene", "total"}
    the_bus = next(e for e in response.entities if e.cls == "bus")
    assert the_bus.region == "front_center" and the_bus.HasField("position") and the_bus.HasField("box")
    assert 0.3 <= the_bus.score <= 1.0
    # The wire result reads back as the result the core computes in process.
    core = PerceptionCore(detector=centernet)
    try:
        local = await core.detect(bus)
    finally:
        await core.close()
    untimed: dict[str, object] = {"timings_ms": {}}
    assert result_from_proto(response).model_copy(update=untimed) == local.model_copy(update=untimed)


async def test_batch_keeps_order(served: Served, bus: bytes, dog: bytes) -> None:
    request = perception_pb2.DetectBatchRequest(frames=[_frame(dog), _frame(bus), _frame(dog)])
    response = await served.stub.DetectBatch(request)
    sizes = [(r.image_width, r.image_height) for r in response.results]
    assert sizes == [(640, 480), (810, 1080), (640, 480)]
    assert "cyclist" in {e.cls for e in response.results[0].entities}
    assert response.results[0].entities == response.results[2].entities
    empty = await served.stub.DetectBatch(perception_pb2.DetectBatchRequest())
    assert list(empty.results) == []


async def _status(call: Awaitable[object]) -> grpc.aio.AioRpcError:
    with pytest.raises(grpc.aio.AioRpcError) as err:
        await call
    return err.value


async def test_corrupt_or_unsupported_frames_are_invalid_argument(served: Served, bus: bytes) -> None:
    truncated = bus[: len(bus) // 2]
    for data, message in [
        (truncated, "corrupt JPEG: "),
        (b"GIF89a" + bytes(64), "unsupported image format (looks like GIF): send JPEG or PNG"),
        (b"", "the image is empty"),
        (b"\x89PNG\r\n\x1a\n" + bytes(8), "corrupt PNG: the IHDR header is missing"),
    ]:
        err = await _status(served.stub.Detect(_frame(data)))
        assert err.code() is grpc.StatusCode.INVALID_ARGUMENT
        assert (err.details() or "").startswith(message)
    err = await _status(
        served.stub.DetectBatch(perception_pb2.DetectBatchRequest(frames=[_frame(bus), _frame(truncated)]))
    )
    assert err.code() is grpc.StatusCode.INVALID_ARGUMENT
    assert (err.details() or "").startswith("frame 1: corrupt JPEG")


async def test_limits_are_out_of_range(served: Served, centernet: CenterNetDetector, bus: bytes) -> None:
    err = await _status(served.stub.DetectBatch(perception_pb2.DetectBatchRequest(frames=[_frame(bus)] * 4)))
    assert err.code() is grpc.StatusCode.OUT_OF_RANGE
    assert err.details() == "the batch has 4 frames; the limit is 3"
    async with _serve(PerceptionCore(PerceptionSettings(max_pixels=640 * 480), detector=centernet)) as small:
        err = await _status(small.stub.Detect(_frame(bus)))
    assert err.code() is grpc.StatusCode.OUT_OF_RANGE
    assert err.details() == "the image is 810x1080 = 874800 pixels; the limit is 307200"


async def test_health_and_reflection(served: Served) -> None:
    health = health_pb2_grpc.HealthStub(served.channel)
    for service in ("", SERVICE_NAME):
        r = await health.Check(health_pb2.HealthCheckRequest(service=service))
        assert r.status == health_pb2.HealthCheckResponse.SERVING
    reflect = reflection_pb2_grpc.ServerReflectionStub(served.channel)
    call = reflect.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]))
    names = [s.name async for r in call for s in r.list_services_response.service]
    assert SERVICE_NAME == "guardad.v1.Perception"
    assert {SERVICE_NAME, "grpc.health.v1.Health", "grpc.reflection.v1alpha.ServerReflection"} <= set(names)


async def test_not_serving_until_the_model_is_loaded(
    centernet_path: Path, tmp_path: Path, bus: bytes
) -> None:
    async with _serve(PerceptionCore(PerceptionSettings(model_path=tmp_path / "absent.onnx"))) as served:
        health = health_pb2_grpc.HealthStub(served.channel)
        r = await health.Check(health_pb2.HealthCheckRequest(service=SERVICE_NAME))
        assert r.status == health_pb2.HealthCheckResponse.NOT_SERVING
        err = await _status(served.stub.Detect(_frame(bus)))
        assert err.code() is grpc.StatusCode.UNAVAILABLE
    core = PerceptionCore(PerceptionSettings(model_path=centernet_path))
    async with _serve(core) as served:
        health = health_pb2_grpc.HealthStub(served.channel)
        r = await health.Check(health_pb2.HealthCheckRequest())
        assert r.status == health_pb2.HealthCheckResponse.NOT_SERVING
        await core.start()
        r = await health.Check(health_pb2.HealthCheckRequest())
        assert r.status == health_pb2.HealthCheckResponse.SERVING
        assert (await served.stub.Detect(_frame(bus))).entities
