"""Detector label vocabularies and their mapping onto the project's entity classes.

Detectors speak their own label names (COCO-80 for the default model and for stock YOLO exports; anything
for a custom model). :func:`category_of` folds them, with common synonyms, into the few categories the scene
needs.
"""

from __future__ import annotations

from enum import StrEnum

COCO80: tuple[str, ...] = (
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat", "traffic light",
    "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog", "horse", "sheep", "cow",
    "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella", "handbag", "tie", "suitcase", "frisbee",
    "skis", "snowboard", "sports ball", "kite", "baseball bat", "baseball glove", "skateboard", "surfboard",
    "tennis racket", "bottle", "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple",
    "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch",
    "potted plant", "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard",
    "cell phone", "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors",
    "teddy bear", "hair drier", "toothbrush",
)  # fmt: skip


class Category(StrEnum):
    """What a detection means for the scene."""

    PERSON = "person"
    BICYCLE = "bicycle"
    CYCLIST = "cyclist"
    MOTORCYCLE = "motorcycle"
    CAR = "car"
    BUS = "bus"
    TRUCK = "truck"
    VEHICLE = "vehicle"
    TRAFFIC_LIGHT = "traffic_light"
    STOP_SIGN = "stop_sign"


_SYNONYMS: dict[str, Category] = {
    "person": Category.PERSON,
    "pedestrian": Category.PERSON,
    "bicycle": Category.BICYCLE,
    "bike": Category.BICYCLE,
    "cyclist": Category.CYCLIST,
    "rider": Category.CYCLIST,
    "motorcycle": Category.MOTORCYCLE,
    "motorbike": Category.MOTORCYCLE,
    "car": Category.CAR,
    "bus": Category.BUS,
    "truck": Category.TRUCK,
    "van": Category.VEHICLE,
    "vehicle": Category.VEHICLE,
    "traffic light": Category.TRAFFIC_LIGHT,
    "trafficlight": Category.TRAFFIC_LIGHT,
    "stop sign": Category.STOP_SIGN,
    "stop": Category.STOP_SIGN,
}


def category_of(label: str) -> Category | None:
    """The scene category of a detector label (case, ``_`` and ``-`` insensitive), or None if irrelevant."""
    key = " ".join(label.lower().replace("_", " ").replace("-", " ").split())
    return _SYNONYMS.get(key)
