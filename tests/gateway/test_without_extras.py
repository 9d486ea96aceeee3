"""A gateway on a base install (no ``perception`` extra), simulated here by reporting the extra's modules
missing; tests/test_install.py checks the real thing in a fresh virtual environment."""

from __future__ import annotations

import base64

import httpx
import pytest

from services.core.settings import ServerSettings
from services.gateway import app as gateway_app
from services.gateway.app import build_gateway
from services.gateway.ports import UnavailablePerception
from services.gateway.rest import create_app
from services.gateway.settings import GatewaySettings

STEP = {
    "session_id": "car-1",
    "seq": 1,
    "timestamp": 0.0,
    "action": {"lateral": "straight", "longitudinal": "accelerate"},
    "environment": {"traffic_light": "red"},
}


async def test_without_the_perception_extra_a_frame_gets_400_naming_it(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(gateway_app, "_missing_perception_extra", lambda: ("cv2", "onnxruntime"))
    core = await build_gateway(GatewaySettings(auth_disabled=True, perception=True))
    try:
        assert isinstance(core.perception, UnavailablePerception)
        assert "guardad[perception]" in caplog.text
        transport = httpx.ASGITransport(app=create_app(ServerSettings(), core))
        async with httpx.AsyncClient(transport=transport, base_url="http://gateway") as client:
            assert (await client.get("/health/ready")).status_code == 200  # detections are served
            decided = await client.post("/v1/guard/check", json=STEP)
            assert decided.status_code == 200 and decided.json()["violation"] is True
            frame = {"jpeg_b64": base64.b64encode(b"\xff\xd8\xff").decode()}
            r = await client.post("/v1/guard/check", json={**STEP, "seq": 2, "frame": frame})
            assert r.status_code == 400
            assert r.json()["error"] == "InvalidInput"
            assert "pip install 'guardad[perception]'" in r.json()["detail"] and "cv2" in r.json()["detail"]
    finally:
        await core.close()
