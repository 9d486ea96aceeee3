"""The TF.js -> ONNX conversion against an independent numpy evaluation of the same TF.js graph."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import pytest
from PIL import Image

from services.perception.centernet import CenterNetDetector, decode_centernet
from services.perception.models import CONVERTER_VERSION, SOURCE, is_valid_model
from services.perception.tfjs import load_tfjs_graph
from services.perception.tfjs_to_onnx import ConversionError, convert
from tests.perception.tfjs_reference import Interpreter

THRESHOLD = 0.2


@pytest.fixture(scope="module")
def reference_run(
    centernet_json: Path, centernet: CenterNetDetector, sample: Callable[[str], Path]
) -> dict[str, np.ndarray]:
    """The numpy interpreter and onnxruntime on the same real photo at the graph's native 512x512."""
    image = Image.open(sample("bus.jpg")).convert("RGB").resize((512, 512), Image.Resampling.BILINEAR)
    pixels = np.asarray(image).astype(np.float64)[None]
    ref = Interpreter(centernet_json).run(
        {"tower_0/images": pixels}, ["tower_0/keypoints", "tower_0/wh", "tower_0/detections"]
    )
    keypoints, wh = centernet.run(pixels.astype(np.float32))
    return {
        "ref_keypoints": ref["tower_0/keypoints"][0].transpose(2, 0, 1),
        "ref_wh": ref["tower_0/wh"][0].transpose(2, 0, 1),
        "ref_detections": ref["tower_0/detections"][0],
        "keypoints": keypoints,
        "wh": wh,
    }


def test_heads_match_the_numpy_evaluation(reference_run: dict[str, np.ndarray]) -> None:
    r = reference_run
    assert r["keypoints"].shape == r["ref_keypoints"].shape == (80, 128, 128)
    np.testing.assert_allclose(r["keypoints"], r["ref_keypoints"], atol=1e-4)
    # wh is in input pixels (up to ~500): float32 vs float64 through ~60 layers.
    np.testing.assert_allclose(r["wh"], r["ref_wh"], atol=0.02, rtol=1e-4)
    assert r["keypoints"].max() > 0.5  # a real photo, real detections: not an all-zero agreement


def test_decoder_matches_the_graphs_own_decoding(reference_run: dict[str, np.ndarray]) -> None:
    """Our threshold-first peak decode finds exactly the graph's top-k detections above the threshold."""
    r = reference_run
    boxes, scores, classes = decode_centernet(r["keypoints"], r["wh"], THRESHOLD)
    ref = r["ref_detections"]
    ref = ref[ref[:, 4] >= THRESHOLD]
    assert len(ref) >= 4
    assert len(boxes) == len(ref)
    order = np.argsort(-scores)
    np.testing.assert_array_equal(classes[order], ref[:, 5].astype(int))
    np.testing.assert_allclose(scores[order], ref[:, 4], atol=1e-4)
    np.testing.assert_allclose(boxes[order], ref[:, :4], atol=0.05)


def test_cached_model_is_valid_and_labelled(centernet_path: Path) -> None:
    assert is_valid_model(centernet_path)
    model = onnx.load(str(centernet_path))
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["source"] == SOURCE and meta["converter_version"] == CONVERTER_VERSION
    assert [i.name for i in model.graph.input] == ["images"]
    assert [o.name for o in model.graph.output] == ["keypoints", "wh"]


def test_converter_rejects_unknown_ops(centernet_json: Path) -> None:
    graph = load_tfjs_graph(centernet_json)
    # The decode tail (MaxPool, TopKV2, ...) is deliberately out of scope.
    with pytest.raises(ConversionError, match="unsupported op"):
        convert(graph, ["tower_0/detections"], reference_hw=(512, 512))
