"""Build the configured detector backend."""

from __future__ import annotations

from .centernet import CenterNetDetector
from .detection import Detector
from .models import default_model_path
from .settings import PerceptionSettings
from .torchscript import TorchScriptDetector  # imports torch only when a TorchScriptDetector is built
from .yolo import YoloOnnxDetector


def load_detector(settings: PerceptionSettings) -> Detector:
    """The detector that ``settings`` ask for, loaded and ready (NotReady if its model cannot be loaded)."""
    s = settings
    if s.backend == "centernet":
        return CenterNetDetector(
            s.model_path or default_model_path(),
            input_size=s.input_size,
            score_threshold=s.score_threshold,
            iou_threshold=s.iou_threshold,
            max_detections=s.max_detections,
            threads=s.threads,
        )
    assert s.model_path is not None  # the settings validator requires it for these backends
    if s.backend == "yolo":
        return YoloOnnxDetector(
            s.model_path,
            labels_path=s.labels_path,
            input_size=s.input_size,
            layout=s.yolo_layout,
            score_threshold=s.score_threshold,
            iou_threshold=s.iou_threshold,
            max_detections=s.max_detections,
            threads=s.threads,
        )
    return TorchScriptDetector(
        s.model_path,
        labels_path=s.labels_path,
        input_size=s.input_size,
        layout=s.yolo_layout,
        score_threshold=s.score_threshold,
        iou_threshold=s.iou_threshold,
        max_detections=s.max_detections,
        threads=s.threads,
    )
