"""The perception core: frame bytes in, entities and environment out. Stateless; no transport code.

CPU-bound work (decoding, inference, post-processing) runs on a thread pool beside the event loop, so a server
built on this core keeps answering (health checks, other requests) while frames are processed. onnxruntime,
Pillow and numpy release the GIL in their heavy parts, so ``workers`` threads use that many cores.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from types import TracebackType

from pydantic import BaseModel, ConfigDict, Field

from services.core.domain import Entity, Environment
from services.core.errors import GuardError, NotReady, TooLarge

from .detection import Detector
from .geometry import GroundProjector
from .scene import ObservedLight, build_scene
from .settings import PerceptionSettings

_PROJECTOR_CACHE_SIZE = 16


class PerceptionResult(BaseModel):
    """What one frame shows, in the ego frame, plus how long each stage took."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    entities: tuple[Entity, ...] = Field(description="Traffic participants, nearest first.")
    environment: Environment = Field(description="The governing traffic light and the visible signs.")
    traffic_lights: tuple[ObservedLight, ...] = Field(description="Every detected light and its colour.")
    image_width: int = Field(description="Frame width in pixels (boxes are in frame pixels).")
    image_height: int = Field(description="Frame height in pixels.")
    model: str = Field(description="The detector that produced this result.")
    timings_ms: dict[str, float] = Field(description="Milliseconds per stage: decode, detect, scene, total.")


class PerceptionCore:
    """Decode, detect and ground frames. Build it, ``await start()`` (loads the model), then ``detect``.

    ``detector`` replaces the configured backend (tests, embedding a custom model); the core is then ready
    at once.
    """

    def __init__(
        self, settings: PerceptionSettings | None = None, *, detector: Detector | None = None
    ) -> None:
        self.settings = settings or PerceptionSettings()
        self._detector = detector
        self._executor = ThreadPoolExecutor(
            max_workers=self.settings.workers, thread_name_prefix="perception"
        )
        self._projectors: dict[tuple[int, int], GroundProjector] = {}

    @property
    def ready(self) -> bool:
        """True once the detector's model is loaded."""
        return self._detector is not None

    @property
    def detector(self) -> Detector:
        if self._detector is None:
            raise NotReady("the perception model is not loaded yet")
        return self._detector

    async def start(self) -> None:
        """Load the configured detector off the event loop (NotReady if it cannot be loaded)."""
        if self._detector is None:
            from .backends import load_detector  # onnxruntime and onnx: the perception extra

            loop = asyncio.get_running_loop()
            self._detector = await loop.run_in_executor(self._executor, load_detector, self.settings)

    async def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)

    async def __aenter__(self) -> PerceptionCore:
        await self.start()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    async def detect(self, image_bytes: bytes) -> PerceptionResult:
        """Perceive one JPEG/PNG frame. InvalidInput: corrupt or unsupported image; TooLarge: over limits."""
        detector = self.detector  # fail fast, before queueing, when not ready
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, self._process, detector, image_bytes)

    async def detect_batch(self, frames: Sequence[bytes]) -> list[PerceptionResult]:
        """Perceive several frames concurrently (up to ``workers`` at a time); results in input order.

        A frame that fails fails the batch, with its index in the message.
        """
        if len(frames) > self.settings.max_batch:
            raise TooLarge(f"the batch has {len(frames)} frames; the limit is {self.settings.max_batch}")
        detector = self.detector
        loop = asyncio.get_running_loop()
        futures = [loop.run_in_executor(self._executor, self._process, detector, f) for f in frames]
        results = await asyncio.gather(*futures, return_exceptions=True)
        out: list[PerceptionResult] = []
        for index, result in enumerate(results):
            if isinstance(result, GuardError):
                raise type(result)(f"frame {index}: {result.message}") from result
            if isinstance(result, BaseException):
                raise result
            out.append(result)
        return out

    def process(self, image_bytes: bytes) -> PerceptionResult:
        """The synchronous pipeline on the calling thread (benchmarks, scripts)."""
        return self._process(self.detector, image_bytes)

    def _process(self, detector: Detector, image_bytes: bytes) -> PerceptionResult:
        from .imaging import decode_image  # OpenCV and Pillow: the perception extra (cached after the first)

        s = self.settings
        t0 = time.perf_counter()
        image = decode_image(
            image_bytes, max_bytes=s.max_image_bytes, max_pixels=s.max_pixels, min_size=detector.input_size
        )
        t1 = time.perf_counter()
        detections = detector.detect(image.pixels)
        t2 = time.perf_counter()
        frame_size = (image.width, image.height)
        scene = build_scene(
            detections,
            pixels=image.pixels,
            scale=image.scale,
            projector=self._projector(frame_size),
            frame_size=frame_size,
        )
        t3 = time.perf_counter()
        return PerceptionResult(
            entities=scene.entities,
            environment=scene.environment,
            traffic_lights=scene.lights,
            image_width=image.width,
            image_height=image.height,
            model=detector.name,
            timings_ms={
                "decode": (t1 - t0) * 1e3,
                "detect": (t2 - t1) * 1e3,
                "scene": (t3 - t2) * 1e3,
                "total": (t3 - t0) * 1e3,
            },
        )

    def _projector(self, frame_size: tuple[int, int]) -> GroundProjector:
        projector = self._projectors.get(frame_size)
        if projector is None:
            if len(self._projectors) >= _PROJECTOR_CACHE_SIZE:
                self._projectors.clear()  # frame sizes rarely change; this only bounds odd clients
            projector = GroundProjector(self.settings.camera, frame_size)
            self._projectors[frame_size] = projector
        return projector
