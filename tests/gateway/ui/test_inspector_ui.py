"""The inspector UI in a real browser: headless Chromium (Debian's package) driven by selenium, against the
embedded gateway (build_gateway: real logic, revision and, after `make models`, perception) on a real uvicorn.

Screenshots go to tests/gateway/ui/screenshots/ (git-ignored) for a person to look at.
"""

from __future__ import annotations

import base64
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.gateway.app import build_gateway
from services.gateway.core import GatewayCore
from services.gateway.settings import GatewaySettings
from services.logic.settings import LogicSettings
from tests.gateway.ui.browser import chromium_driver, gateway_in_thread, wait_for

pytest.importorskip("selenium", reason="selenium is in the dev extra")

from selenium.webdriver.common.by import By  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]
BUS = ROOT / "models" / "test-images" / "bus.jpg"
MODEL = ROOT / "models" / "centernet.onnx"
SHOTS = Path(__file__).parent / "screenshots"
KEY = "ui-test-key"
AUTH = {"authorization": f"Bearer {KEY}"}
HAS_FRAME = BUS.exists() and MODEL.exists()


@pytest.fixture(scope="module")
def server() -> Iterator[str]:
    """The embedded gateway, with auth, on a free port."""

    async def build() -> GatewayCore:
        return await build_gateway(
            GatewaySettings(api_keys=f"{KEY}=ui", perception=HAS_FRAME), LogicSettings()
        )

    with gateway_in_thread(build, "ui-test-server") as url:
        yield url


def steps() -> list[dict[str, Any]]:
    base = {"session_id": "drive-1", "timestamp": 0.0}
    out: list[dict[str, Any]] = [
        {**base, "seq": 1, "action": {"text": "The ego vehicle is going straight. The ego vehicle is driving slowly."},
         "environment": {"traffic_light": "green"}, "ego": {"speed": 4.0}},
        {**base, "seq": 2, "timestamp": 0.5,
         "action": {"text": "The ego vehicle is going straight. The ego vehicle is driving fast."},
         "environment": {"traffic_light": "red"}, "ego": {"speed": 8.0}},
        {**base, "seq": 3, "timestamp": 1.0, "action": {"lateral": "turn_left", "longitudinal": "accelerate"},
         "entities": [{"id": "ped7", "class": "pedestrian", "position": [9.0, 0.5], "velocity": [0.0, -1.2]}]},
    ]  # fmt: skip
    if HAS_FRAME:
        frame = {"jpeg_b64": base64.b64encode(BUS.read_bytes()).decode()}
        out.append(
            {**base, "seq": 4, "timestamp": 1.5, "action": {"text": "Keep going straight."}, "frame": frame}
        )
    return out


def test_inspector_shows_sessions_reasons_frames_and_live_steps(server: str) -> None:
    SHOTS.mkdir(exist_ok=True)
    sent = steps()
    with httpx.Client(base_url=server, headers=AUTH, timeout=10.0) as api, chromium_driver() as driver:
        for body in sent:
            r = api.post("/v1/guard/check", json=body)
            assert r.status_code == 200, r.text
        assert api.get("/v1/sessions/drive-1/decisions").json()["decisions"][1]["decision"]["revised"]

        # The page asks for the key once, then lists the session with its counts.
        driver.get(server + "/ui")
        key_box = wait_for(lambda: driver.find_element(By.ID, "key"), message="the key prompt")
        assert key_box.is_displayed()
        key_box.send_keys(KEY)
        driver.find_element(By.CSS_SELECTOR, "#login button").click()
        row = wait_for(
            lambda: driver.find_element(By.CSS_SELECTOR, 'tr[data-session="drive-1"]'), message="session row"
        )
        cells = [c.text for c in row.find_elements(By.TAG_NAME, "td")]
        assert cells[0] == "drive-1" and cells[1] == str(len(sent)) and int(cells[2]) >= 2
        assert KEY not in driver.current_url
        driver.save_screenshot(str(SHOTS / "sessions.png"))

        # The timeline: one row per step, the revised step with its reasons.
        row.find_element(By.TAG_NAME, "a").click()
        rows = wait_for(
            lambda: (
                len(found := driver.find_elements(By.CSS_SELECTOR, "#timeline tbody tr")) == len(sent)
                and found
            ),
            message="timeline rows",
        )
        assert [r.get_attribute("data-seq") for r in rows] == [str(s["seq"]) for s in reversed(sent)]
        red = driver.find_element(By.CSS_SELECTOR, '#timeline tr[data-seq="2"]')
        assert "revised" in (red.get_attribute("class") or "")
        assert (
            "stop_for_red" in red.text and "Solid_Red_Light" in red.text and "Red light detected" in red.text
        )
        assert "straight / accelerate" in red.text or "straight / keep" in red.text  # the proposed action
        assert "straight / decelerate" in red.text  # the final one: the closest the red light allows
        assert "logic" in red.text and "total" in red.text
        chart = driver.find_element(By.CSS_SELECTOR, "#zhat-chart")
        assert chart.find_elements(By.CSS_SELECTOR, 'polyline[data-constraint="stop_for_red"]')

        if HAS_FRAME:
            canvas = wait_for(
                lambda: (
                    (c := driver.find_element(By.ID, "frame-canvas")).get_attribute("data-boxes")
                    not in (None, "0")
                    and c
                ),
                message="frame overlay drawn",
            )
            assert canvas.is_displayed() and canvas.get_attribute("data-seq") == "4"
            assert int(canvas.get_attribute("width") or 0) > 300
            overlay = api.get("/v1/sessions/drive-1/frames/4/overlay").json()
            assert overlay["image_stored"] and [e for e in overlay["entities"] if e["box"]]
            assert int(canvas.get_attribute("data-boxes") or 0) == sum(
                1 for e in overlay["entities"] if e["box"]
            ) + len(overlay["traffic_lights"])
            assert api.get("/v1/sessions/drive-1/frames/4").headers["content-type"] == "image/jpeg"
        driver.save_screenshot(str(SHOTS / "session.png"))

        # A new step appears live (event stream), without a reload.
        wait_for(lambda: driver.find_element(By.ID, "live").is_displayed(), message="live indicator")
        new = {"session_id": "drive-1", "seq": 9, "timestamp": 5.0, "action": {"text": "Turn left."},
               "environment": {"traffic_light": "red"}}  # fmt: skip
        assert api.post("/v1/guard/check", json=new).status_code == 200
        fresh = wait_for(
            lambda: driver.find_element(By.CSS_SELECTOR, '#timeline tr[data-seq="9"]'), message="live row"
        )
        assert "stop_for_red" in fresh.text
        first = driver.find_element(By.CSS_SELECTOR, "#timeline tbody tr")
        assert first.get_attribute("data-seq") == "9"
        steps_chip = driver.find_element(By.CSS_SELECTOR, '.chip[data-count="steps"]')
        assert steps_chip.text.startswith(str(len(sent) + 1))
        driver.save_screenshot(str(SHOTS / "live.png"))

        severe = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not severe, severe  # no script errors, no blocked (external) loads
