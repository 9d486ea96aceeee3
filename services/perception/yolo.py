"""Bring-your-own YOLO: ultralytics ONNX exports run with onnxruntime, on letterboxed input.

Output layouts (``nc`` classes; boxes in letterboxed input pixels):

- ``v8`` (YOLOv8, YOLO11): ``[1, 4 + nc, N]``, rows ``cx, cy, w, h, class scores...``.
- ``v5``: ``[1, N, 5 + nc]``, columns ``cx, cy, w, h, objectness, class scores...``.
- ``end2end`` (YOLOv10/YOLO26, or ``nms=True`` exports): ``[1, K, 6]``: ``x1, y1, x2, y2, score, class``.

Class names come from the model metadata ``names`` (ultralytics writes ``{0: 'person', ...}``), else from a
labels file (one name per line), else COCO-80 when the model has 80 classes (and for end-to-end outputs, whose
shape does not tell the class count).
"""

from __future__ import annotations

import ast
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .detection import Detection, RGBImage, finish_detections
from .imaging import resize_rgb
from .labels import COCO80
from .onnx_session import metadata, open_session
from .settings import YoloLayout

LETTERBOX_FILL = 114  # ultralytics' grey padding
E2E_MAX_ROWS = 1000  # [1, K, 6] with K above this is a v5 single-class model, not an end-to-end one


class Letterbox:
    """Resize keeping the aspect ratio, then pad to the network size (centred), as ultralytics does."""

    def __init__(self, image_wh: tuple[int, int], input_wh: tuple[int, int]) -> None:
        (w, h), (in_w, in_h) = image_wh, input_wh
        self.ratio = min(in_w / w, in_h / h)
        self.new_wh = (max(round(w * self.ratio), 1), max(round(h * self.ratio), 1))
        self.pad = ((in_w - self.new_wh[0]) / 2.0, (in_h - self.new_wh[1]) / 2.0)
        self.offset = (round(self.pad[0] - 0.1), round(self.pad[1] - 0.1))
        self.input_wh = input_wh

    def apply(self, image: RGBImage) -> RGBImage:
        in_w, in_h = self.input_wh
        resized = resize_rgb(image, self.new_wh)
        canvas = np.full((in_h, in_w, 3), LETTERBOX_FILL, dtype=np.uint8)
        x0, y0 = self.offset
        canvas[y0 : y0 + self.new_wh[1], x0 : x0 + self.new_wh[0]] = resized
        return canvas

    def unmap(self, boxes: NDArray[np.float32]) -> NDArray[np.float32]:
        """Boxes ``[N, 4]`` from letterboxed input pixels back to image pixels."""
        x0, y0 = self.offset
        out = boxes.copy()
        out[:, 0::2] = (out[:, 0::2] - x0) / self.ratio
        out[:, 1::2] = (out[:, 1::2] - y0) / self.ratio
        return out


def to_chw_tensor(image: RGBImage) -> NDArray[np.float32]:
    """``[1, 3, H, W]`` float32 in 0..1, the input ultralytics exports expect."""
    return np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32) * np.float32(1.0 / 255.0)


def parse_names(raw: str) -> tuple[str, ...]:
    """Class names from an ultralytics ``names`` metadata string: a dict literal ``{0: 'person'}`` or list."""
    value = ast.literal_eval(raw)  # literals only: safe on untrusted text
    if isinstance(value, Mapping):
        return tuple(str(value[k]) for k in sorted(value, key=int))
    if isinstance(value, Sequence) and not isinstance(value, str):
        return tuple(str(v) for v in value)
    raise ValueError(f"names metadata is neither a dict nor a list: {raw[:80]!r}")


def read_labels(path: Path) -> tuple[str, ...]:
    """Class names from a labels file: one per line, blank lines ignored."""
    return tuple(line.strip() for line in path.read_text().splitlines() if line.strip())


def resolve_names(meta_names: str | None, labels_path: Path | None) -> tuple[str, ...] | None:
    if meta_names:
        return parse_names(meta_names)
    if labels_path is not None:
        return read_labels(labels_path)
    return None


def resolve_layout(
    shape: tuple[int, ...], num_classes: int | None, layout: YoloLayout = "auto"
) -> YoloLayout:
    """The layout of a ``[1, A, B]`` output, from the shape and (when known) the class count."""
    if len(shape) != 3 or shape[0] != 1:
        raise ValueError(f"YOLO output must be [1, A, B]; got {list(shape)}")
    if layout != "auto":
        return layout
    _, a, b = shape
    if num_classes is not None:
        if a == 4 + num_classes and b != 5 + num_classes:
            return "v8"
        if b == 5 + num_classes and not (b == 6 and a <= E2E_MAX_ROWS):
            return "v5"
        if b == 6:
            return "end2end"
    if b == 6 and a <= E2E_MAX_ROWS:
        return "end2end"
    return "v8" if a < b else "v5"


def decode_yolo(
    output: NDArray[np.float32], layout: YoloLayout
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.intp]]:
    """``(boxes xyxy, scores, class ids)`` from one raw output ``[1, A, B]`` of a resolved layout."""
    pred = output[0]
    if layout == "end2end":
        return (
            pred[:, :4].astype(np.float32),
            pred[:, 4].astype(np.float32),
            pred[:, 5].astype(np.intp),
        )
    if layout == "v8":
        pred = pred.T  # [N, 4 + nc]
        class_scores = pred[:, 4:]
    else:
        class_scores = pred[:, 5:] * pred[:, 4:5]  # class probability x objectness
    if class_scores.shape[1] == 0:
        raise ValueError(f"YOLO output {list(output.shape)} has no class columns for layout {layout!r}")
    class_ids = class_scores.argmax(axis=1)
    scores = class_scores[np.arange(len(pred)), class_ids]
    cx, cy, w, h = pred[:, 0], pred[:, 1], pred[:, 2], pred[:, 3]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1).astype(np.float32)
    return boxes, scores.astype(np.float32), class_ids.astype(np.intp)


def _class_count(shape: tuple[int, ...], layout: YoloLayout) -> int | None:
    if layout == "v8":
        return shape[1] - 4
    if layout == "v5":
        return shape[2] - 5
    return None


class YoloPostprocess:
    """Layout-aware decoding shared by the ONNX and TorchScript YOLO backends."""

    def __init__(
        self,
        *,
        names: tuple[str, ...] | None,
        layout: YoloLayout,
        score_threshold: float,
        iou_threshold: float,
        max_detections: int,
    ) -> None:
        self.names = names
        self.layout = layout
        self.score_threshold = score_threshold
        self.iou_threshold = iou_threshold
        self.max_detections = max_detections

    def labels_for(self, shape: tuple[int, ...], layout: YoloLayout) -> Sequence[str]:
        if self.names is not None:
            return self.names
        return COCO80 if _class_count(shape, layout) == len(COCO80) or layout == "end2end" else ()

    def __call__(
        self, output: NDArray[np.float32], letterbox: Letterbox, image_wh: tuple[int, int]
    ) -> list[Detection]:
        shape = tuple(int(d) for d in output.shape)
        layout = resolve_layout(shape, len(self.names) if self.names else None, self.layout)
        boxes, scores, class_ids = decode_yolo(output, layout)
        return finish_detections(
            letterbox.unmap(boxes),
            scores,
            class_ids,
            self.labels_for(shape, layout),
            score_threshold=self.score_threshold,
            iou_threshold=self.iou_threshold,
            max_detections=self.max_detections,
            image_wh=image_wh,
            apply_nms=layout != "end2end",
        )


class YoloOnnxDetector:
    """An ultralytics YOLO ONNX export. Thread-safe."""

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
        self.session = open_session(model_path, threads=threads)
        model_input = self.session.get_inputs()[0]
        self._input_name: str = model_input.name
        dims = list(model_input.shape)
        # A static [1, 3, H, W] input fixes the size; dynamic dims take the configured size.
        if len(dims) == 4 and isinstance(dims[2], int) and isinstance(dims[3], int):
            input_size = (dims[3], dims[2])
        self._input_size = input_size
        self._path = model_path
        self.postprocess = YoloPostprocess(
            names=resolve_names(metadata(self.session).get("names"), labels_path),
            layout=layout,
            score_threshold=score_threshold,
            iou_threshold=iou_threshold,
            max_detections=max_detections,
        )

    @property
    def name(self) -> str:
        return f"yolo-onnx {self._path.name} {self._input_size[0]}x{self._input_size[1]}"

    @property
    def input_size(self) -> tuple[int, int]:
        return self._input_size

    def detect(self, image: RGBImage) -> list[Detection]:
        height, width = image.shape[:2]
        letterbox = Letterbox((width, height), self._input_size)
        tensor = to_chw_tensor(letterbox.apply(image))
        output = self.session.run(None, {self._input_name: tensor})[0]
        return self.postprocess(np.asarray(output, dtype=np.float32), letterbox, (width, height))
