"""PerceptionSettings: environment variables, validation, documentation."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import BaseModel, ValidationError

from services.perception import CameraConfig, PerceptionSettings


def test_environment_variables(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GUARDAD_PERCEPTION_SCORE_THRESHOLD", "0.45")
    monkeypatch.setenv("GUARDAD_PERCEPTION_INPUT_WIDTH", "512")
    monkeypatch.setenv("GUARDAD_PERCEPTION_CAMERA__HFOV_DEG", "95")
    monkeypatch.setenv("GUARDAD_PERCEPTION_CAMERA__HEIGHT_M", "1.6")
    settings = PerceptionSettings()
    assert settings.score_threshold == 0.45
    assert settings.input_size == (512, 320)
    assert settings.camera.hfov_deg == 95 and settings.camera.height_m == 1.6


def test_defaults_match_the_measured_configuration() -> None:
    settings = PerceptionSettings()
    assert settings.backend == "centernet"
    assert settings.input_size == (416, 320)
    assert settings.threads == 1
    assert settings.score_threshold == 0.3
    assert settings.camera.lane_half_width_m == 1.75


def test_other_backends_need_a_model_path(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="needs model_path"):
        PerceptionSettings(backend="yolo")
    assert PerceptionSettings(backend="yolo", model_path=tmp_path / "m.onnx").backend == "yolo"
    with pytest.raises(ValidationError):
        PerceptionSettings(score_threshold=1.5)


@pytest.mark.parametrize("model", [PerceptionSettings, CameraConfig])
def test_every_field_is_documented(model: type[BaseModel]) -> None:
    assert model.__doc__
    undocumented = [name for name, field in model.model_fields.items() if not field.description]
    assert undocumented == []
