"""PerceptionCore: readiness, batching, errors, and inference off the event loop."""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from services.core.domain import EntityClass, Sign, TrafficLight
from services.core.errors import InvalidInput, NotReady, TooLarge
from services.perception import Detection, Detector, PerceptionCore, PerceptionSettings
from tests.perception.conftest import encode


class FakeDetector:
    """Returns fixed detections relative to the pixels it is given; optionally slow."""

    def __init__(self, delay: float = 0.0) -> None:
        self.delay = delay
        self.shapes: list[tuple[int, ...]] = []
        self.threads: set[str] = set()

    @property
    def name(self) -> str:
        return "fake"

    @property
    def input_size(self) -> tuple[int, int]:
        return (416, 320)

    def detect(self, image: np.ndarray) -> list[Detection]:
        self.shapes.append(image.shape)
        self.threads.add(threading.current_thread().name)
        if self.delay:
            time.sleep(self.delay)
        h, w = image.shape[:2]
        return [
            Detection("car", (0.4 * w, 0.55 * h, 0.6 * w, 0.7 * h), 0.9),
            Detection("traffic light", (0.45 * w, 0.05 * h, 0.5 * w, 0.2 * h), 0.8),
            Detection("stop sign", (0.8 * w, 0.3 * h, 0.85 * w, 0.35 * h), 0.6),
        ]


def street(width: int = 640, height: int = 480) -> np.ndarray:
    pixels = np.full((height, width, 3), 90, np.uint8)
    pixels[int(0.05 * height) : int(0.2 * height), int(0.45 * width) : int(0.5 * width)] = (255, 30, 30)
    return pixels


def test_fake_detector_is_a_detector() -> None:
    assert isinstance(FakeDetector(), Detector)


async def test_result_has_entities_environment_and_timings() -> None:
    core = PerceptionCore(detector=FakeDetector())
    assert core.ready
    result = await core.detect(encode(street(), "PNG"))
    assert [e.cls for e in result.entities] == [EntityClass.CAR]
    assert result.environment.traffic_light is TrafficLight.RED
    assert result.environment.signs == (Sign.STOP,)
    assert result.model == "fake"
    assert result.timings_ms["total"] >= result.timings_ms["detect"] >= 0
    assert result.model_dump(mode="json")["entities"][0]["cls"] == "car"


async def test_big_frames_are_decoded_smaller_but_reported_in_frame_pixels() -> None:
    detector = FakeDetector()
    core = PerceptionCore(detector=detector)
    result = await core.detect(encode(street(1920, 1440), "JPEG", quality=95))
    assert detector.shapes == [(360, 480, 3)]  # JPEG DCT scaling to 1/4, still above the 416x320 input
    assert (result.image_width, result.image_height) == (1920, 1440)
    car = result.entities[0]
    assert car.box == pytest.approx((768, 792, 1152, 1008))
    assert result.environment.traffic_light is TrafficLight.RED


async def test_not_ready_until_started(centernet_path: Path) -> None:
    core = PerceptionCore(PerceptionSettings(model_path=centernet_path))
    assert not core.ready
    with pytest.raises(NotReady):
        await core.detect(encode(street()))
    async with core:
        assert core.ready
        assert core.detector.input_size == (416, 320)


async def test_a_missing_model_is_not_ready(tmp_path: Path) -> None:
    core = PerceptionCore(PerceptionSettings(model_path=tmp_path / "absent.onnx"))
    with pytest.raises(NotReady, match="does not exist"):
        await core.start()
    assert not core.ready
    await core.close()


async def test_batches_keep_order_and_report_the_failing_frame() -> None:
    core = PerceptionCore(PerceptionSettings(max_batch=3, workers=2), detector=FakeDetector())
    results = await core.detect_batch([encode(street(640, 480)), encode(street(320, 240), "PNG")])
    assert [(r.image_width, r.image_height) for r in results] == [(640, 480), (320, 240)]
    assert await core.detect_batch([]) == []
    with pytest.raises(InvalidInput, match="frame 1: unsupported image format"):
        await core.detect_batch([encode(street()), b"GIF89a...."])
    with pytest.raises(TooLarge, match="4 frames; the limit is 3"):
        await core.detect_batch([encode(street())] * 4)


async def test_limits_come_from_settings() -> None:
    core = PerceptionCore(PerceptionSettings(max_pixels=640 * 480 - 1), detector=FakeDetector())
    with pytest.raises(TooLarge, match="pixels"):
        await core.detect(encode(street()))
    with pytest.raises(InvalidInput, match="corrupt JPEG"):
        await core.detect(encode(street(320, 240))[:200])


async def test_inference_runs_off_the_event_loop_and_in_parallel() -> None:
    detector = FakeDetector(delay=0.25)
    core = PerceptionCore(PerceptionSettings(workers=2), detector=detector)
    ticks = 0

    async def ticker() -> None:
        nonlocal ticks
        while True:
            await asyncio.sleep(0.01)
            ticks += 1

    task = asyncio.create_task(ticker())
    start = time.perf_counter()
    await core.detect_batch([encode(street())] * 2)
    elapsed = time.perf_counter() - start
    task.cancel()
    assert ticks >= 10  # the loop kept running while frames were processed
    assert elapsed < 0.45  # two 0.25 s frames side by side on two workers
    assert all(name.startswith("perception") for name in detector.threads)
    await core.close()
