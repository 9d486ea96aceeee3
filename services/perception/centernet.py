"""The default detector: MobileNetV3-CenterNet (COCO-80) converted from TF.js, run with onnxruntime.

The ONNX model (see :mod:`services.perception.models`) takes ``images``: ``[1, H, W, 3]`` float32 RGB in
0..255 (H, W multiples of 32) and returns the two CenterNet heads at stride 4: ``keypoints``
``[1, 80, H/4, W/4]`` (per-class centre heatmaps, already sigmoid) and ``wh`` ``[1, 4, H/4, W/4]`` (distances
in input pixels from the centre cell to the box's left, top, right and bottom edges). Decoding follows the
original graph: a peak is a cell that equals the 3x3 max of its neighbourhood; its box is
``[4x - l, 4y - t, 4x + r, 4y + b]``.

``detect`` runs the network through an onnxruntime IOBinding whose outputs are preallocated buffers, one set
per thread: onnxruntime writes the heads straight into them instead of allocating outputs and copying each
into a new numpy array (2.8 MB a frame at 416x320), which is a measurable part of the pipeline's overhead.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .detection import Detection, RGBImage, finish_detections
from .imaging import resize_rgb
from .labels import COCO80
from .onnx_session import metadata, open_session

NETWORK_STRIDE = 32  # the backbone's total stride: input sizes must be multiples of it
_DY, _DX = (d.reshape(1, 9) for d in np.mgrid[-1:2, -1:2])


class CenterNetDetector:
    """CenterNet heads decoded in numpy, with per-class NMS. Thread-safe (onnxruntime sessions are)."""

    def __init__(
        self,
        model_path: Path,
        *,
        input_size: tuple[int, int] = (416, 320),
        score_threshold: float = 0.3,
        iou_threshold: float = 0.5,
        max_detections: int = 100,
        threads: int = 1,
    ) -> None:
        if input_size[0] % NETWORK_STRIDE or input_size[1] % NETWORK_STRIDE:
            raise ValueError(f"CenterNet input size {input_size} must be multiples of {NETWORK_STRIDE}")
        self.session = open_session(model_path, threads=threads)
        meta = metadata(self.session)
        self.labels: tuple[str, ...] = tuple(json.loads(meta["names"])) if "names" in meta else COCO80
        self.stride = int(meta.get("stride", 4))
        self._input_size = input_size
        self.score_threshold = score_threshold
        self.iou_threshold = iou_threshold
        self.max_detections = max_detections
        self._input_name: str = self.session.get_inputs()[0].name
        self._output_names: tuple[str, ...] = tuple(o.name for o in self.session.get_outputs())
        self._bound = threading.local()

    @property
    def name(self) -> str:
        return f"centernet-mobilenetv3 {self._input_size[0]}x{self._input_size[1]}"

    @property
    def input_size(self) -> tuple[int, int]:
        return self._input_size

    def preprocess(self, image: RGBImage) -> NDArray[np.float32]:
        """The network input for ``image``: stretched to the input size, NHWC float32 0..255."""
        return resize_rgb(image, self._input_size).astype(np.float32)[None]

    def run(self, tensor: NDArray[np.float32]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Run the network on a preprocessed tensor; returns the ``(keypoints, wh)`` heads of image 0."""
        keypoints, wh = self.session.run(None, {self._input_name: tensor})
        return keypoints[0], wh[0]

    def _run_bound(self, tensor: NDArray[np.float32]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Like :meth:`run`, but the heads are this thread's reusable buffers, overwritten by its next call."""
        bound: _Binding | None = getattr(self._bound, "binding", None)
        if bound is None:
            bound = self._bound.binding = _Binding(self, tensor.shape[1:3])
        return bound.run(self.session, self._input_name, tensor)

    def detect(self, image: RGBImage) -> list[Detection]:
        height, width = image.shape[:2]
        keypoints, wh = self._run_bound(self.preprocess(image))
        scale = (width / self._input_size[0], height / self._input_size[1])
        return self.decode(keypoints, wh, scale=scale, image_wh=(width, height))

    def decode(
        self,
        keypoints: NDArray[np.float32],
        wh: NDArray[np.float32],
        *,
        scale: tuple[float, float] = (1.0, 1.0),
        image_wh: tuple[int, int] | None = None,
    ) -> list[Detection]:
        """Detections from the heads of one image; ``scale`` maps network-input pixels to image pixels."""
        boxes, scores, class_ids = decode_centernet(keypoints, wh, self.score_threshold, self.stride)
        boxes *= np.array([scale[0], scale[1], scale[0], scale[1]], np.float32)
        if image_wh is None:
            image_wh = (
                round(keypoints.shape[2] * self.stride * scale[0]),
                round(keypoints.shape[1] * self.stride * scale[1]),
            )
        return finish_detections(
            boxes,
            scores,
            class_ids,
            self.labels,
            score_threshold=self.score_threshold,
            iou_threshold=self.iou_threshold,
            max_detections=self.max_detections,
            image_wh=image_wh,
        )


class _Binding:
    """An IOBinding with preallocated output buffers for one thread (the input size is fixed per detector)."""

    def __init__(self, detector: CenterNetDetector, input_hw: tuple[int, ...]) -> None:
        h, w = (d // detector.stride for d in input_hw)
        classes = detector.session.get_outputs()[0].shape[1]
        self.keypoints = np.empty(
            (1, classes if isinstance(classes, int) else len(detector.labels), h, w), np.float32
        )
        self.wh = np.empty((1, 4, h, w), np.float32)
        self.binding = detector.session.io_binding()
        for name, buffer in zip(detector._output_names, (self.keypoints, self.wh), strict=True):
            self.binding.bind_output(name, "cpu", 0, np.float32, buffer.shape, buffer.ctypes.data)

    def run(
        self, session: Any, input_name: str, tensor: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        self.binding.bind_cpu_input(input_name, np.ascontiguousarray(tensor))
        try:
            session.run_with_iobinding(self.binding)
        finally:
            self.binding.clear_binding_inputs()  # do not keep the frame's tensor alive until the next call
        return self.keypoints[0], self.wh[0]


def decode_centernet(
    keypoints: NDArray[np.float32], wh: NDArray[np.float32], threshold: float, stride: int = 4
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.intp]]:
    """Peaks of ``keypoints`` ``[C, h, w]`` scoring ``threshold`` or more, boxes from ``wh`` ``[4, h, w]``.

    Thresholding first keeps this cheap: only the few candidate cells get the 3x3 local-maximum test that the
    original graph runs as a full max-pool.
    """
    _, h, w = keypoints.shape
    # Cells where any class reaches the threshold (a max over classes is much cheaper than a 3-D nonzero).
    cells = np.flatnonzero(keypoints.max(axis=0) >= threshold)
    cell_scores = keypoints.reshape(keypoints.shape[0], -1)[:, cells]  # [C, n]
    cls, which = np.nonzero(cell_scores >= threshold)
    ys, xs = np.divmod(cells[which], w)
    scores = cell_scores[cls, which]
    # The 3x3 neighbourhood of every candidate in one gather; clipping at the border compares a cell with
    # itself, which is what the original max-pool's -inf padding amounts to.
    yy = np.minimum(np.maximum(ys[:, None] + _DY, 0), h - 1)  # np.clip's wrapper costs more on tiny arrays
    xx = np.minimum(np.maximum(xs[:, None] + _DX, 0), w - 1)
    peak = scores >= keypoints[cls[:, None], yy, xx].max(axis=1)
    cls, ys, xs, scores = cls[peak], ys[peak], xs[peak], scores[peak]
    dist: NDArray[Any] = wh[:, ys, xs]  # [4, n]: left, top, right, bottom
    cx = (xs * stride).astype(np.float32)
    cy = (ys * stride).astype(np.float32)
    boxes = np.stack([cx - dist[0], cy - dist[1], cx + dist[2], cy + dist[3]], axis=1).astype(np.float32)
    return boxes, scores.astype(np.float32), cls.astype(np.intp)
