"""Bring-your-own ONNX YOLO, on generated models that emit each ultralytics output layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.perception.yolo import Letterbox, YoloOnnxDetector, parse_names, resolve_layout
from tests.perception.fake_yolo import NAMES, check, end2end_output, frame, make_model, v5_output, v8_output


@pytest.mark.parametrize("layout_output", [v8_output, v5_output, end2end_output])
def test_each_ultralytics_layout_decodes_to_the_same_boxes(tmp_path: Path, layout_output: object) -> None:
    output = layout_output()  # type: ignore[operator]
    path = make_model(tmp_path / "m.onnx", output, names=repr(NAMES), input_hw=(640, 640))
    detector = YoloOnnxDetector(path, score_threshold=0.3)
    assert detector.input_size == (640, 640)
    check(detector.detect(frame()))


def test_names_from_a_labels_file_and_a_dynamic_input(tmp_path: Path) -> None:
    labels = tmp_path / "labels.txt"
    labels.write_text("person\ncar\n\ntraffic light\n")
    path = make_model(tmp_path / "m.onnx", v8_output(), names=None, input_hw=None)
    detector = YoloOnnxDetector(path, labels_path=labels, input_size=(640, 640))
    check(detector.detect(frame()))


def test_80_class_models_without_names_get_coco_names(tmp_path: Path) -> None:
    out = np.zeros((1, 84, 100), np.float32)
    out[0, :4, 0] = (320, 320, 50, 50)
    out[0, 4 + 9, 0] = 0.7  # COCO class 9 is "traffic light"
    detector = YoloOnnxDetector(make_model(tmp_path / "m.onnx", out, names=None, input_hw=(640, 640)))
    assert [d.label for d in detector.detect(frame())] == ["traffic light"]


def test_layout_resolution() -> None:
    assert resolve_layout((1, 84, 8400), 80) == "v8"
    assert resolve_layout((1, 84, 8400), None) == "v8"
    assert resolve_layout((1, 25200, 85), 80) == "v5"
    assert resolve_layout((1, 25200, 85), None) == "v5"
    assert resolve_layout((1, 300, 6), 80) == "end2end"
    assert resolve_layout((1, 300, 6), None) == "end2end"
    # One class: v5 is [1, N, 6] too; a large N is v5, a short list is end-to-end.
    assert resolve_layout((1, 25200, 6), 1) == "v5"
    assert resolve_layout((1, 300, 6), 1) == "end2end"
    assert resolve_layout((1, 5, 8400), 1) == "v8"
    assert resolve_layout((1, 300, 6), 80, "v5") == "v5"
    with pytest.raises(ValueError, match=r"\[1, A, B\]"):
        resolve_layout((84, 8400), 80)


def test_ultralytics_names_metadata() -> None:
    assert parse_names("{0: 'person', 2: 'car', 1: 'bicycle'}") == ("person", "bicycle", "car")
    assert parse_names("['a', 'b']") == ("a", "b")
    with pytest.raises(ValueError):
        parse_names("__import__('os')")


def test_letterbox_centres_the_frame_and_unmaps_boxes() -> None:
    box = Letterbox((640, 480), (640, 640))
    image = np.full((480, 640, 3), 7, np.uint8)
    canvas = box.apply(image)
    assert canvas.shape == (640, 640, 3)
    assert (canvas[:80] == 114).all() and (canvas[560:] == 114).all() and (canvas[80:560] == 7).all()
    unmapped = box.unmap(np.array([[0, 80, 640, 560]], np.float32))
    np.testing.assert_allclose(unmapped, [[0, 0, 640, 480]])
    tall = Letterbox((810, 1080), (640, 640))
    assert tall.new_wh == (480, 640) and tall.offset == (80, 0)
