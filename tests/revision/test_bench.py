"""The revision benchmark runs and writes its report (a few decisions only, against the session's llama-server:
timing is `make bench`'s job)."""

from __future__ import annotations

import json
from pathlib import Path

from bench.revision import run
from services.revision.llm_server import LlamaServer


def test_bench_writes_json_and_markdown(tmp_path: Path, llama: LlamaServer) -> None:
    results = run(tmp_path, iterations=1, plain_iterations=20, warmup=0, model_url=llama.base_url)
    saved = json.loads((tmp_path / "revision.json").read_text())
    assert saved == json.loads(json.dumps(results))
    for key in ("no_violation", "conservative", "template_g", "llm_g"):
        assert saved[key]["median_ms"] > 0 and saved[key]["p99_ms"] >= saved[key]["median_ms"]
    assert saved["no_violation"]["outcomes"] == {"none": 20}
    assert saved["conservative"]["outcomes"] == {"conservative": 20}
    assert {"cpu", "cores", "python"} <= set(saved["machine"])
    report = (tmp_path / "revision.md").read_text()
    assert "LLM G" in report and saved["machine"]["cpu"] in report
