"""Perception: camera frames to grounded entities (class, box, score, ego-frame position, region), the
governing traffic light and visible signs.

The public API is re-exported here; the modules behind it each do one job:

- :mod:`.core`: :class:`PerceptionCore` (async, stateless; decoding limits; thread pool) and its result.
- :mod:`.settings`: :class:`PerceptionSettings` (``GUARDAD_PERCEPTION_*``).
- :mod:`.detection`: the :class:`Detector` interface and shared post-processing (NMS).
- :mod:`.centernet`, :mod:`.yolo`, :mod:`.torchscript`: the backends; :mod:`.backends` picks one.
- :mod:`.models`: fetches and converts the default model (``make models``); :mod:`.tfjs`,
  :mod:`.tfjs_to_onnx`: the TF.js reader and converter it uses.
- :mod:`.imaging`, :mod:`.geometry`, :mod:`.traffic_light`, :mod:`.scene`, :mod:`.labels`: the pipeline steps.

Importing this package (or its result and settings types) needs no optional dependency; the backends and the
image decoding need the ``perception`` extra (:func:`missing_extra` says what is not installed).

Errors follow :mod:`services.core.errors`: InvalidInput (corrupt or unsupported frame), TooLarge (bytes,
pixels, batch size), NotReady (model not loaded).
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .core import PerceptionCore, PerceptionResult
    from .detection import Detection, Detector
    from .geometry import CameraConfig, GroundProjector
    from .scene import ObservedLight
    from .settings import PerceptionSettings
    from .traffic_light import LightColour

__all__ = [
    "EXTRA_MODULES",
    "CameraConfig",
    "Detection",
    "Detector",
    "GroundProjector",
    "LightColour",
    "ObservedLight",
    "PerceptionCore",
    "PerceptionResult",
    "PerceptionSettings",
    "missing_extra",
]

EXTRA_MODULES = ("cv2", "onnx", "onnxruntime", "PIL")
"""What the ``perception`` extra brings (``pip install 'guardad[perception]'``): OpenCV, ONNX, onnxruntime,
Pillow. Only the detector backends and the image decoding import them."""

_EXPORTS = {
    "PerceptionCore": ".core",
    "PerceptionResult": ".core",
    "Detection": ".detection",
    "Detector": ".detection",
    "CameraConfig": ".geometry",
    "GroundProjector": ".geometry",
    "ObservedLight": ".scene",
    "PerceptionSettings": ".settings",
    "LightColour": ".traffic_light",
}


def missing_extra() -> tuple[str, ...]:
    """The modules of the ``perception`` extra that are not installed (empty when it is)."""
    return tuple(m for m in EXTRA_MODULES if importlib.util.find_spec(m) is None)


def __getattr__(name: str) -> Any:
    # The re-exports load on first use, so importing a light module of this package (its settings, its
    # result types) never pulls in the extra's OpenCV and onnxruntime.
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module, __name__), name)
