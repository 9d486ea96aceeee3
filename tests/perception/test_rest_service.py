"""The perception service's REST API: in process (httpx.ASGITransport) over the real default model, and once
over a real uvicorn server on a free port."""

from __future__ import annotations

import asyncio
import base64
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
from PIL import Image

from services.core.settings import ServerSettings
from services.perception import PerceptionCore, PerceptionSettings
from services.perception.centernet import CenterNetDetector
from services.perception.rest import create_app
from tests.perception.conftest import encode

MAX_BODY = 1024 * 1024
DETECT, BATCH = "/v1/perception/detect", "/v1/perception/detect:batch"


@pytest.fixture(scope="module")
def bus(sample: Callable[[str], Path]) -> bytes:
    return sample("bus.jpg").read_bytes()


@pytest.fixture(scope="module")
def dog_png(sample: Callable[[str], Path]) -> bytes:
    """The dog photo as a 640x480 PNG (a dashcam-sized frame)."""
    photo = Image.open(sample("dog.jpg")).convert("RGB").resize((640, 480), Image.Resampling.BILINEAR)
    return encode(np.asarray(photo), "PNG")


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def _classes(result: dict[str, Any]) -> list[str]:
    return sorted(e["class"] for e in result["entities"])


def _without_timings(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k != "timings_ms"}


@asynccontextmanager
async def _client(core: PerceptionCore, max_body: int = MAX_BODY) -> AsyncIterator[httpx.AsyncClient]:
    app = create_app(ServerSettings(max_body_bytes=max_body), core)
    try:
        async with httpx.AsyncClient(
            transport=httpx.ASGITransport(app=app), base_url="http://perception"
        ) as c:
            yield c
    finally:
        await core.close()


@pytest.fixture
async def client(centernet: CenterNetDetector) -> AsyncIterator[httpx.AsyncClient]:
    settings = PerceptionSettings(max_batch=3, workers=2)
    async with _client(PerceptionCore(settings, detector=centernet)) as c:
        yield c


async def test_multipart_and_base64_json_give_the_same_result(client: httpx.AsyncClient, bus: bytes) -> None:
    r = await client.post(DETECT, files={"frame": ("bus.jpg", bus, "image/jpeg")})
    assert r.status_code == 200, r.text
    result = r.json()
    assert set(result) == {
        "entities",
        "environment",
        "traffic_lights",
        "image_width",
        "image_height",
        "model",
        "timings_ms",
    }
    assert _classes(result).count("bus") == 1 and _classes(result).count("pedestrian") >= 2
    assert (result["image_width"], result["image_height"]) == (810, 1080)
    assert result["model"] == "centernet-mobilenetv3 416x320"
    assert result["environment"] == {"traffic_light": "none", "signs": []}
    assert set(result["timings_ms"]) == {"decode", "detect", "scene", "total"}
    bus_entity = next(e for e in result["entities"] if e["class"] == "bus")
    assert bus_entity["region"] == "front_center" and len(bus_entity["position"]) == 2
    as_json = await client.post(DETECT, json={"jpeg_b64": _b64(bus)})
    assert as_json.status_code == 200, as_json.text
    assert _without_timings(as_json.json()) == _without_timings(result)


async def test_png_base64_with_line_breaks(client: httpx.AsyncClient, dog_png: bytes) -> None:
    encoded = _b64(dog_png)
    wrapped = "\n".join(encoded[i : i + 76] for i in range(0, len(encoded), 76))
    r = await client.post(DETECT, json={"png_b64": wrapped})
    assert r.status_code == 200, r.text
    assert "cyclist" in _classes(r.json())
    assert (r.json()["image_width"], r.json()["image_height"]) == (640, 480)


async def test_batches_keep_order(client: httpx.AsyncClient, bus: bytes, dog_png: bytes) -> None:
    r = await client.post(
        BATCH, files=[("frame", ("bus.jpg", bus, "image/jpeg")), ("frame", ("dog.png", dog_png, "image/png"))]
    )
    assert r.status_code == 200, r.text
    sizes = [(x["image_width"], x["image_height"]) for x in r.json()["results"]]
    assert sizes == [(810, 1080), (640, 480)]
    r = await client.post(BATCH, json={"frames": [{"png_b64": _b64(dog_png)}, {"jpeg_b64": _b64(bus)}]})
    assert r.status_code == 200, r.text
    results = r.json()["results"]
    assert "cyclist" in _classes(results[0]) and "bus" in _classes(results[1])
    assert (await client.post(BATCH, json={"frames": []})).json() == {"results": []}


async def _error(response: httpx.Response, status: int) -> Any:
    assert response.status_code == status, response.text
    return response.json()


async def test_bad_base64_and_bad_json_are_400_with_the_reason(client: httpx.AsyncClient, bus: bytes) -> None:
    body = await _error(await client.post(DETECT, json={"jpeg_b64": "not*base64"}), 400)
    assert body["error"] == "InvalidInput"
    assert body["detail"][0]["loc"] == "jpeg_b64" and "not valid base64" in body["detail"][0]["msg"]
    body = await _error(await client.post(DETECT, json={"jpeg_b64": _b64(bus)[:-3]}), 400)
    assert "not valid base64" in body["detail"][0]["msg"]
    body = await _error(await client.post(DETECT, json={"jpeg_b64": "/9j/", "png_b64": "iVBO"}), 400)
    assert "exactly one of jpeg_b64 or png_b64" in body["detail"][0]["msg"]
    body = await _error(await client.post(DETECT, json={}), 400)
    assert "exactly one of" in body["detail"][0]["msg"]
    body = await _error(await client.post(DETECT, json={"png_b64": _b64(bus)}), 400)
    assert "png_b64 holds a JPEG image: send it as jpeg_b64" in body["detail"][0]["msg"]
    body = await _error(await client.post(DETECT, json={"image_b64": "AAAA"}), 400)
    assert any(d["loc"] == "image_b64" for d in body["detail"])
    body = await _error(
        await client.post(BATCH, json={"frames": [{"jpeg_b64": _b64(bus)}, {"jpeg_b64": 3}]}), 400
    )
    assert body["detail"][0]["loc"] == "frames.1.jpeg_b64"
    r = await client.post(DETECT, content=b"{not json", headers={"content-type": "application/json"})
    assert (await _error(r, 400))["error"] == "InvalidInput"


async def test_corrupt_or_unsupported_images_are_400(client: httpx.AsyncClient, bus: bytes) -> None:
    truncated = bus[: len(bus) // 2]
    body = await _error(await client.post(DETECT, files={"frame": ("bus.jpg", truncated)}), 400)
    assert body["error"] == "InvalidInput" and body["detail"].startswith("corrupt JPEG")
    body = await _error(await client.post(DETECT, json={"jpeg_b64": _b64(b"GIF89a" + bytes(64))}), 400)
    assert body["detail"] == "unsupported image format (looks like GIF): send JPEG or PNG"
    body = await _error(await client.post(DETECT, files={"frame": ("empty.jpg", b"")}), 400)
    assert body["detail"] == "the image is empty"
    r = await client.post(BATCH, files=[("frame", ("a.jpg", bus)), ("frame", ("b.jpg", truncated))])
    assert (await _error(r, 400))["detail"].startswith("frame 1: corrupt JPEG")


async def test_malformed_requests_are_400(client: httpx.AsyncClient, bus: bytes) -> None:
    cases: list[tuple[str, dict[str, Any], str]] = [
        (DETECT, {"files": {"frame": (None, b"text, not a file")}}, "must be a file part"),
        (DETECT, {"files": {"image": ("bus.jpg", bus)}}, "unexpected form field 'image'"),
        (
            DETECT,
            {"files": [("frame", ("a.jpg", bus)), ("frame", ("b.jpg", bus))]},
            "expected one 'frame' file, got 2",
        ),
        (
            DETECT,
            {"data": {}, "files": {}, "headers": {"content-type": "multipart/form-data"}},
            "malformed multipart",
        ),
        (
            DETECT,
            {"content": bus, "headers": {"content-type": "image/jpeg"}},
            "unsupported content type 'image/jpeg'",
        ),
        (DETECT, {"content": bus}, "unsupported content type '(none)'"),
    ]
    for path, kwargs, message in cases:
        body = await _error(await client.post(path, **kwargs), 400)
        assert message in body["detail"], (kwargs, body)


async def test_oversize_is_413(
    client: httpx.AsyncClient, centernet: CenterNetDetector, bus: bytes, dog_png: bytes
) -> None:
    # The body limit (ServerSettings.max_body_bytes), before the body is read.
    body = await _error(await client.post(DETECT, files={"frame": ("big.png", bytes(MAX_BODY + 1))}), 413)
    assert body["error"] == "TooLarge" and "request body over" in body["detail"]
    # The frame limits (PerceptionSettings): bytes, then pixels; and the batch size.
    small = PerceptionSettings(max_image_bytes=256 * 1024, max_pixels=640 * 480)
    async with _client(PerceptionCore(small, detector=centernet)) as c:
        body = await _error(await c.post(DETECT, files={"frame": ("dog.png", dog_png)}), 413)
        assert body["detail"] == f"the image is {len(dog_png)} bytes; the limit is {256 * 1024}"
        body = await _error(await c.post(DETECT, json={"jpeg_b64": _b64(bus)}), 413)
        assert body["detail"] == "the image is 810x1080 = 874800 pixels; the limit is 307200"
    body = await _error(await client.post(BATCH, files=[("frame", ("a.jpg", bus))] * 4), 413)
    assert body["detail"] == "the batch has 4 frames; the limit is 3"


async def test_health_and_openapi(client: httpx.AsyncClient) -> None:
    assert (await client.get("/health/live")).json() == {"status": "live"}
    r = await client.get("/health/ready")
    assert r.status_code == 200 and r.json() == {"status": "ready"}
    spec = (await client.get("/openapi.json")).json()
    for path in (DETECT, BATCH):
        content = spec["paths"][path]["post"]["requestBody"]["content"]
        assert set(content) == {"multipart/form-data", "application/json"}


async def test_not_ready_without_a_loaded_model(tmp_path: Path, bus: bytes) -> None:
    core = PerceptionCore(PerceptionSettings(model_path=tmp_path / "absent.onnx"))
    async with _client(core) as client:
        assert (await client.get("/health/live")).status_code == 200
        r = await client.get("/health/ready")
        assert r.status_code == 503
        assert r.json() == {"error": "NotReady", "detail": "the detector model is not loaded"}
        body = await _error(await client.post(DETECT, files={"frame": ("bus.jpg", bus)}), 503)
        assert body["error"] == "NotReady"


async def test_over_a_real_uvicorn_server(centernet: CenterNetDetector, bus: bytes) -> None:
    core = PerceptionCore(detector=centernet)
    app = create_app(ServerSettings(max_body_bytes=MAX_BODY), core)
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="off")
    )
    task = asyncio.create_task(server.serve())
    try:
        while not server.started:
            assert not task.done(), "uvicorn did not start"
            await asyncio.sleep(0.01)
        port = server.servers[0].sockets[0].getsockname()[1]
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}") as client:
            assert (await client.get("/health/ready")).status_code == 200
            r = await client.post(DETECT, files={"frame": ("bus.jpg", bus, "image/jpeg")})
            assert r.status_code == 200 and "bus" in _classes(r.json())
            r = await client.post(DETECT, content=bytes(MAX_BODY + 1), headers={"content-type": "image/jpeg"})
            assert r.status_code == 413
    finally:
        server.should_exit = True
        await task
        await core.close()
