"""The TorchScript backend on a scripted module that emits a fixed YOLOv8 layout (skipped without torch)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from services.perception.torchscript import TorchScriptDetector
from tests.perception.fake_yolo import EXPECTED, NAMES, check, frame, v8_output

torch = pytest.importorskip("torch", reason="torch is optional: pip install '.[torchscript]'")


class FixedYolo(torch.nn.Module):  # type: ignore[misc]
    def __init__(self, output: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("fixed", torch.from_numpy(output))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.fixed + 0.0 * images.mean()


def save(path: Path, config: dict[str, object] | None) -> Path:
    extra = {"config.txt": json.dumps(config)} if config is not None else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # TorchScript is deprecated upstream
        torch.jit.save(torch.jit.script(FixedYolo(v8_output())), str(path), _extra_files=extra)
    return path


def test_torchscript_yolo_with_ultralytics_metadata(tmp_path: Path) -> None:
    config: dict[str, object] = {"names": {str(k): v for k, v in NAMES.items()}, "imgsz": [640, 640]}
    detector = TorchScriptDetector(save(tmp_path / "m.torchscript", config), input_size=(320, 320))
    assert detector.input_size == (640, 640)  # from the embedded imgsz
    check(detector.detect(frame()), EXPECTED)


def test_torchscript_names_from_a_labels_file(tmp_path: Path) -> None:
    labels = tmp_path / "labels.txt"
    labels.write_text("\n".join(NAMES.values()))
    detector = TorchScriptDetector(save(tmp_path / "m.torchscript", None), labels_path=labels)
    check(detector.detect(frame()), EXPECTED)
