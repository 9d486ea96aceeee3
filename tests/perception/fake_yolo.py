"""Fake YOLO models that emit each ultralytics output layout deterministically, and their expected boxes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from services.perception.detection import Box, Detection

NAMES = {0: "person", 1: "car", 2: "traffic light"}
# Boxes in letterboxed 640x640 input pixels (a 640x480 frame sits 80 px down).
CANDIDATES = [
    # (cx, cy, w, h), class, score
    ((320.0, 320.0, 100.0, 200.0), 0, 0.9),  # a person
    ((324.0, 322.0, 100.0, 200.0), 0, 0.6),  # the same person again: NMS drops it
    ((324.0, 322.0, 100.0, 200.0), 1, 0.5),  # a car at the same place: another class, kept
    ((100.0, 150.0, 40.0, 40.0), 2, 0.8),  # a traffic light
    ((500.0, 400.0, 50.0, 50.0), 1, 0.1),  # below the score threshold
]
EXPECTED: list[tuple[str, Box, float]] = [
    ("person", (270.0, 140.0, 370.0, 340.0), 0.9),
    ("traffic light", (80.0, 50.0, 120.0, 90.0), 0.8),
    ("car", (274.0, 142.0, 374.0, 342.0), 0.5),
]


def v8_output() -> np.ndarray:
    out = np.zeros((1, 4 + len(NAMES), len(CANDIDATES)), np.float32)
    for i, (box, cls, score) in enumerate(CANDIDATES):
        out[0, :4, i] = box
        out[0, 4 + cls, i] = score
    return out


def v5_output() -> np.ndarray:
    out = np.zeros((1, len(CANDIDATES), 5 + len(NAMES)), np.float32)
    for i, (box, cls, score) in enumerate(CANDIDATES):
        out[0, i, :4] = box
        out[0, i, 4] = 1.0 if score > 0.5 else 0.5  # objectness x class probability = score
        out[0, i, 5 + cls] = score / out[0, i, 4]
    return out


def end2end_output() -> np.ndarray:
    rows = [(1, 0.9, 0), (3, 0.8, 3), (2, 0.5, 2), (4, 0.1, 4)]  # already de-duplicated, like NMS inside
    out = np.zeros((1, 300, 6), np.float32)
    for row, (i, score, _) in enumerate(rows):
        (cx, cy, w, h), cls, _ = CANDIDATES[i if i != 1 else 0]
        out[0, row] = (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2, score, cls)
    return out


def make_model(
    path: Path, output: np.ndarray, *, names: str | None, input_hw: tuple[int, int] | None
) -> Path:
    """An ONNX graph whose output is ``output`` (plus 0 x mean(images), so it really consumes the input)."""
    dims: list[int | str] = [1, 3, *(input_hw or ("h", "w"))]
    graph = helper.make_graph(
        [
            helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
            helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
            helper.make_node("Add", ["fixed", "nothing"], ["output0"]),
        ],
        "fake_yolo",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, dims)],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(output.shape))],
        [numpy_helper.from_array(output, "fixed"), numpy_helper.from_array(np.array(0, np.float32), "zero")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    if names is not None:
        model.metadata_props.add(key="names", value=names)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def frame() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)


def check(detections: list[Detection], expected: Sequence[tuple[str, Box, float]] = EXPECTED) -> None:
    got = [(d.label, d.box, d.score) for d in detections]
    assert len(got) == len(expected), got
    for (label, box, score), (e_label, e_box, e_score) in zip(got, expected, strict=True):
        assert label == e_label
        assert score == pytest.approx(e_score, abs=1e-5)
        assert box == pytest.approx(e_box, abs=1e-3)
