"""The perception benchmark runs and writes its report (a few frames only: timing is `make bench`'s job)."""

from __future__ import annotations

import json
from pathlib import Path

from bench.perception import run
from services.perception.centernet import CenterNetDetector


def test_bench_writes_json_and_markdown(tmp_path: Path, centernet: CenterNetDetector) -> None:
    results = run(tmp_path, iterations=4, warmup=1)
    saved = json.loads((tmp_path / "perception.json").read_text())
    assert saved["pipeline_ms"]["n"] == 4
    assert saved["pipeline_ms"]["median"] > 0 and saved["bare_model_ms"]["median"] > 0
    assert results["overhead"] == saved["overhead"]
    assert {"cpu", "cores", "python", "onnxruntime"} <= set(saved["machine"])
    report = (tmp_path / "perception.md").read_text()
    assert "bare model" in report and saved["machine"]["cpu"] in report
