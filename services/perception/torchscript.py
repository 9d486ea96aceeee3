"""TorchScript YOLO backend (ultralytics ``format=torchscript`` exports), on the CPU.

torch is an optional dependency (``pip install '.[torchscript]'``): it is imported only when this backend is
built. The model takes ``[1, 3, H, W]`` float32 RGB in 0..1 (letterboxed) and returns one of the YOLO layouts
of :mod:`services.perception.yolo` (a tuple's first element is used). Class names come from the
``config.txt`` extra file that ultralytics embeds (JSON with ``names`` and ``imgsz``), else a labels file.

TorchScript is deprecated upstream (torch 2.13 warns on ``torch.jit.load``) but still what ultralytics exports
with ``format=torchscript``; the warning is silenced at load, the one place it is raised.
"""

from __future__ import annotations

import json
import threading
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from services.core.errors import NotReady

from .detection import Detection, RGBImage
from .settings import YoloLayout
from .yolo import Letterbox, YoloPostprocess, read_labels, to_chw_tensor


def _import_torch() -> Any:
    try:
        import torch  # type: ignore[import-not-found,unused-ignore]
    except ImportError as exc:
        raise NotReady(
            "the torchscript backend needs torch: pip install 'guardad[torchscript]' (CPU torch==2.13.0)"
        ) from exc
    return torch


class TorchScriptDetector:
    """A TorchScript YOLO model. Thread-safe: torch modules in eval mode under ``inference_mode``."""

    def __init__(
        self,
        model_path: Path,
        *,
        labels_path: Path | None = None,
        input_size: tuple[int, int] = (640, 640),
        layout: YoloLayout = "auto",
        score_threshold: float = 0.3,
        iou_threshold: float = 0.5,
        max_detections: int = 100,
        threads: int = 1,
    ) -> None:
        torch = _import_torch()
        self._torch = torch
        if not model_path.is_file():
            raise NotReady(f"model file {model_path} does not exist")
        with _THREADS_LOCK:
            # torch's intra-op pool is process-wide; the last backend built sets it.
            torch.set_num_threads(threads)
        extra = {"config.txt": ""}
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings(
                    "ignore", message=r".*torch\.jit\.load.*deprecated", category=DeprecationWarning
                )
                self.module = torch.jit.load(str(model_path), map_location="cpu", _extra_files=extra)
        except Exception as exc:  # torch raises RuntimeError and others for bad archives
            raise NotReady(f"cannot load TorchScript model {model_path}: {exc}") from exc
        self.module.eval()
        config = _parse_config(extra["config.txt"])
        names: tuple[str, ...] | None = None
        if isinstance(config.get("names"), dict):
            names = tuple(str(config["names"][k]) for k in sorted(config["names"], key=int))
        elif labels_path is not None:
            names = read_labels(labels_path)
        imgsz = config.get("imgsz")
        if isinstance(imgsz, list) and len(imgsz) == 2:
            input_size = (int(imgsz[1]), int(imgsz[0]))  # ultralytics stores [h, w]
        self._input_size = input_size
        self._path = model_path
        self.postprocess = YoloPostprocess(
            names=names,
            layout=layout,
            score_threshold=score_threshold,
            iou_threshold=iou_threshold,
            max_detections=max_detections,
        )

    @property
    def name(self) -> str:
        return f"torchscript {self._path.name} {self._input_size[0]}x{self._input_size[1]}"

    @property
    def input_size(self) -> tuple[int, int]:
        return self._input_size

    def detect(self, image: RGBImage) -> list[Detection]:
        torch = self._torch
        height, width = image.shape[:2]
        letterbox = Letterbox((width, height), self._input_size)
        tensor = torch.from_numpy(to_chw_tensor(letterbox.apply(image)))
        with torch.inference_mode():
            output = self.module(tensor)
        if isinstance(output, list | tuple):
            output = output[0]
        array = np.asarray(output.detach().cpu().numpy(), dtype=np.float32)
        return self.postprocess(array, letterbox, (width, height))


_THREADS_LOCK = threading.Lock()


def _parse_config(raw: Any) -> dict[str, Any]:
    text = raw.decode() if isinstance(raw, bytes) else str(raw)
    if not text.strip():
        return {}
    try:
        value = json.loads(text)
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}
