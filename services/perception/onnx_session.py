"""onnxruntime session construction with the project's threading defaults."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import onnxruntime as ort  # type: ignore[import-untyped]

from services.core.errors import NotReady


def open_session(model_path: Path, *, threads: int) -> Any:
    """An ``InferenceSession`` on the CPU with ``threads`` intra-op threads and full graph optimisation.

    One intra-op thread is the default because the service scales by running frames side by side (one per
    worker thread or replica), which uses cores better than splitting one small network across them.
    """
    if not model_path.is_file():
        raise NotReady(f"model file {model_path} does not exist (run `make models` for the default model)")
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Idle pool threads spinning for work would steal the cores that other frames run on.
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(model_path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own untyped exception classes
        raise NotReady(f"cannot load model {model_path}: {exc}") from exc


def metadata(session: Any) -> dict[str, str]:
    """The model's ``metadata_props`` (custom key/value metadata), empty when there is none."""
    return dict(session.get_modelmeta().custom_metadata_map)
