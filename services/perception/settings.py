"""Perception settings, read from ``GUARDAD_PERCEPTION_*`` environment variables (nested: ``__``).

Examples: ``GUARDAD_PERCEPTION_BACKEND=yolo``, ``GUARDAD_PERCEPTION_MODEL_PATH=/models/yolo11n.onnx``,
``GUARDAD_PERCEPTION_SCORE_THRESHOLD=0.4``, ``GUARDAD_PERCEPTION_CAMERA__HFOV_DEG=90``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from .geometry import CameraConfig

Backend = Literal["centernet", "yolo", "torchscript"]
YoloLayout = Literal["auto", "v8", "v5", "end2end"]


class PerceptionSettings(BaseSettings):
    """How frames become entities: which detector, its thresholds and input size, limits, and the camera."""

    model_config = SettingsConfigDict(
        env_prefix="GUARDAD_PERCEPTION_", env_nested_delimiter="__", extra="forbid", frozen=True
    )

    backend: Backend = Field(
        default="centernet",
        description="Detector backend: 'centernet' (the default offline COCO model, onnxruntime), 'yolo' "
        "(your ultralytics YOLO export in ONNX), or 'torchscript' (a TorchScript YOLO export; needs torch).",
    )
    model_path: Path | None = Field(
        default=None,
        description="Model file. Default for 'centernet': centernet.onnx in $GUARDAD_MODELS_DIR (else "
        "models/), made by `make models`. Required for 'yolo' and 'torchscript'.",
    )
    labels_path: Path | None = Field(
        default=None,
        description="Class names, one per line, for a YOLO/TorchScript model whose metadata has no 'names' "
        "(ultralytics exports carry them; without either, 80-class models get the COCO names).",
    )
    yolo_layout: YoloLayout = Field(
        default="auto",
        description="Output layout of a YOLO model: 'v8' ([1, 4+nc, N], also YOLO11), 'v5' ([1, N, 5+nc]), "
        "'end2end' ([1, K, 6]: x1, y1, x2, y2, score, class; NMS inside), or 'auto' to infer it from the "
        "shape.",
    )
    input_width: int = Field(
        default=416,
        ge=32,
        le=4096,
        description="Network input width in pixels. CenterNet needs a multiple of 32; 416x320 keeps a "
        "640x480 frame's aspect and runs in about 25 ms on one core. YOLO models with a fixed input size use "
        "their own.",
    )
    input_height: int = Field(
        default=320, ge=32, le=4096, description="Network input height in pixels (see input_width)."
    )
    score_threshold: float = Field(
        default=0.3, ge=0.0, le=1.0, description="Detections scoring below this are dropped."
    )
    iou_threshold: float = Field(
        default=0.5,
        gt=0.0,
        le=1.0,
        description="Per-class NMS: a box overlapping a better box of its class by more than this IoU is "
        "dropped.",
    )
    max_detections: int = Field(
        default=100, ge=1, le=1000, description="At most this many detections a frame."
    )
    threads: int = Field(
        default=1,
        ge=1,
        le=64,
        description="Intra-op threads per inference. One is the best latency per core; scale throughput with "
        "workers or replicas instead.",
    )
    workers: int = Field(
        default=1,
        ge=1,
        le=64,
        description="Frames processed at once (a thread pool beside the event loop). Set it to the cores "
        "available divided by threads.",
    )
    max_image_bytes: int = Field(
        default=8 * 1024 * 1024, ge=1024, description="Largest encoded frame accepted, in bytes (else 413)."
    )
    max_pixels: int = Field(
        default=4096 * 4096,
        ge=1,
        le=80_000_000,
        description="Largest frame accepted, width x height in pixels, checked from the header before "
        "decoding (else 413). Capped below Pillow's own decompression-bomb limit.",
    )
    max_batch: int = Field(default=16, ge=1, le=256, description="Most frames accepted in one batch call.")
    camera: CameraConfig = Field(
        default_factory=CameraConfig,
        description="The camera: field of view or intrinsics, mounting height, pitch or horizon, lane width.",
    )

    @model_validator(mode="after")
    def _model_needed(self) -> PerceptionSettings:
        if self.backend != "centernet" and self.model_path is None:
            raise ValueError(f"backend {self.backend!r} needs model_path")
        return self

    @property
    def input_size(self) -> tuple[int, int]:
        return self.input_width, self.input_height
