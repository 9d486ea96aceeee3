"""The detector interface shared by every backend, and the post-processing steps they have in common."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

Box = tuple[float, float, float, float]
RGBImage = NDArray[np.uint8]
"""An ``H x W x 3`` RGB image."""


@dataclass(frozen=True, slots=True)
class Detection:
    """One detected object: the detector's label, ``[x1, y1, x2, y2]`` in pixels of the input image, score."""

    label: str
    box: Box
    score: float


@runtime_checkable
class Detector(Protocol):
    """An object detector. Implementations are thread-safe: ``detect`` may run on several threads at once."""

    @property
    def name(self) -> str:
        """A short description of the backend and model, for results and logs."""
        ...

    @property
    def input_size(self) -> tuple[int, int]:
        """The network input ``(width, height)``; much larger frames may be decoded at a reduced size."""
        ...

    def detect(self, image: RGBImage) -> list[Detection]:
        """Detect objects in an RGB ``uint8`` image of shape ``H x W x 3``."""
        ...


def box_iou(box: NDArray[np.float32], boxes: NDArray[np.float32]) -> NDArray[np.float32]:
    """IoU of one ``[4]`` box against ``[N, 4]`` boxes (x1, y1, x2, y2)."""
    ix1 = np.maximum(box[0], boxes[:, 0])
    iy1 = np.maximum(box[1], boxes[:, 1])
    ix2 = np.minimum(box[2], boxes[:, 2])
    iy2 = np.minimum(box[3], boxes[:, 3])
    inter = np.maximum(ix2 - ix1, 0) * np.maximum(iy2 - iy1, 0)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    union = area + areas - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0).astype(np.float32)


def nms(boxes: NDArray[np.float32], scores: NDArray[np.float32], iou_threshold: float) -> NDArray[np.intp]:
    """Greedy non-maximum suppression; returns the kept indices, best score first."""
    order = np.argsort(-scores, kind="stable")
    keep: list[int] = []
    while order.size:
        best = int(order[0])
        keep.append(best)
        if order.size == 1:
            break
        rest = order[1:]
        order = rest[box_iou(boxes[best], boxes[rest]) <= iou_threshold]
    return np.asarray(keep, dtype=np.intp)


def batched_nms(
    boxes: NDArray[np.float32],
    scores: NDArray[np.float32],
    class_ids: NDArray[np.integer],
    iou_threshold: float,
) -> NDArray[np.intp]:
    """Per-class NMS in one pass: boxes of different classes are shifted apart so that they never overlap."""
    if boxes.size == 0:
        return np.zeros(0, dtype=np.intp)
    span = float(boxes.max() - min(float(boxes.min()), 0.0)) + 1.0
    shifted = boxes + (class_ids.astype(np.float32) * span)[:, None]
    return nms(shifted.astype(np.float32), scores, iou_threshold)


def finish_detections(
    boxes: NDArray[np.float32],
    scores: NDArray[np.float32],
    class_ids: NDArray[np.integer],
    labels: Sequence[str],
    *,
    score_threshold: float,
    iou_threshold: float,
    max_detections: int,
    image_wh: tuple[int, int],
    apply_nms: bool = True,
) -> list[Detection]:
    """Threshold, clip to the image, per-class NMS, cap, and wrap as :class:`Detection` (best first)."""
    width, height = image_wh
    # Clip to the image (np.clip's wrapper costs more than the work on a few boxes).
    boxes = np.minimum(np.maximum(boxes, 0.0), np.array([width, height, width, height], boxes.dtype))
    # Boxes entirely outside the image collapse to zero size under clipping.
    mask = (scores >= score_threshold) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    boxes, scores, class_ids = boxes[mask], scores[mask], class_ids[mask]
    if apply_nms:
        keep = batched_nms(boxes, scores, class_ids, iou_threshold)
    else:
        keep = np.argsort(-scores, kind="stable")
    keep = keep[:max_detections]
    out = []
    for box, score, cid in zip(
        boxes[keep].tolist(), scores[keep].tolist(), class_ids[keep].tolist(), strict=True
    ):
        label = labels[cid] if 0 <= cid < len(labels) else f"class_{cid}"
        out.append(Detection(label=label, box=(box[0], box[1], box[2], box[3]), score=score))
    return out
