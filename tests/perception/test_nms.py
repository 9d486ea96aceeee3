"""Per-class NMS and the shared detection post-processing."""

from __future__ import annotations

import numpy as np

from services.perception.detection import batched_nms, box_iou, finish_detections, nms


def arr(rows: list[list[float]]) -> np.ndarray:
    return np.asarray(rows, np.float32)


def test_iou() -> None:
    ious = box_iou(arr([[0, 0, 10, 10]])[0], arr([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]]))
    np.testing.assert_allclose(ious, [1.0, 1 / 3, 0.0], rtol=1e-6)


def test_nms_keeps_the_best_of_overlapping_boxes() -> None:
    boxes = arr([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 10.5]])
    scores = arr([[0.5, 0.9, 0.7, 0.4]])[0]
    assert nms(boxes, scores, 0.5).tolist() == [1, 2]
    assert nms(boxes, scores, 0.99).tolist() == [1, 2, 0, 3]
    assert nms(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), 0.5).tolist() == []


def test_nms_is_per_class() -> None:
    boxes = arr([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]])
    scores = arr([[0.9, 0.8, 0.7]])[0]
    assert batched_nms(boxes, scores, np.array([0, 1, 0]), 0.5).tolist() == [0, 1]


def test_finish_thresholds_caps_and_clips() -> None:
    boxes = arr([[-5, -5, 50, 50], [100, 100, 120, 130], [200, 0, 300, 10], [10, 10, 20, 20]])
    scores = arr([[0.9, 0.8, 0.95, 0.2]])[0]
    out = finish_detections(
        boxes,
        scores,
        np.array([0, 1, 0, 1]),
        ["a", "b"],
        score_threshold=0.3,
        iou_threshold=0.5,
        max_detections=2,
        image_wh=(150, 150),
    )
    # [200, 0, 300, 10] lies outside a 150-wide image: dropped after clipping; the cap keeps the best two.
    assert [(d.label, d.box) for d in out] == [
        ("a", (0.0, 0.0, 50.0, 50.0)),
        ("b", (100.0, 100.0, 120.0, 130.0)),
    ]
