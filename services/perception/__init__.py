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

Errors follow :mod:`services.core.errors`: InvalidInput (corrupt or unsupported frame), TooLarge (bytes,
pixels, batch size), NotReady (model not loaded).
"""

from .core import PerceptionCore, PerceptionResult
from .detection import Detection, Detector
from .geometry import CameraConfig, GroundProjector
from .scene import ObservedLight
from .settings import PerceptionSettings
from .traffic_light import LightColour

__all__ = [
    "CameraConfig",
    "Detection",
    "Detector",
    "GroundProjector",
    "LightColour",
    "ObservedLight",
    "PerceptionCore",
    "PerceptionResult",
    "PerceptionSettings",
]
