"""Dockerfile and .dockerignore: one non-root image for every service, with the detector baked in."""

from __future__ import annotations

import fnmatch
import re
from pathlib import Path

import pytest

from services.perception import models
from tests.deploy.helpers import GUARDAD_SERVICES, ROOT, env_names, gateway_has_remote_settings
from tests.deploy.helpers import REMOTE_GATEWAY_ENV as REMOTE

DOCKERFILE = (ROOT / "Dockerfile").read_text(encoding="utf-8")
IMAGE_MODELS = "/opt/guardad/models"


def instructions() -> list[tuple[str, str]]:
    text = re.sub(r"\\\n", " ", DOCKERFILE)
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            keyword, _, rest = line.partition(" ")
            out.append((keyword.upper(), rest.strip()))
    return out


def final_stage() -> list[tuple[str, str]]:
    steps = instructions()
    start = max(i for i, (k, _) in enumerate(steps) if k == "FROM")
    return steps[start:]


def test_base_and_build() -> None:
    steps = instructions()
    assert "ARG PYTHON_IMAGE=python:3.11-slim" in DOCKERFILE
    assert all(rest.startswith("${PYTHON_IMAGE}") for k, rest in steps if k == "FROM")
    runs = " ".join(rest for k, rest in steps if k == "RUN")
    assert 'pip install ".[perception,tracing]"' in runs  # the OTLP exporter: tracing can export
    assert "npm" in runs and "python -m services.perception.models" in runs


def test_runtime_stage() -> None:
    stage = final_stage()
    keywords = dict(stage)
    user = keywords["USER"].split(":")[0]
    assert user not in {"root", "0"}
    assert keywords["ENTRYPOINT"] == '["guardad"]'
    assert keywords["CMD"] == '["serve"]'
    assert set(keywords["EXPOSE"].split()) == {"8080", "50051"}
    assert "/health/live" in keywords["HEALTHCHECK"]
    env = keywords["ENV"]
    assert "GUARDAD_HOST=0.0.0.0" in env
    assert f"GUARDAD_MODELS_DIR={IMAGE_MODELS}" in env
    # No npm in the final image: only the venv and the converted model come from the build stage.
    assert not any(k == "RUN" and "npm" in rest for k, rest in stage)


def test_build_context_keeps_what_the_build_copies() -> None:
    ignored = [
        line.strip()
        for line in (ROOT / ".dockerignore").read_text(encoding="utf-8").splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert {".venv", "models", ".git"} <= set(ignored)
    for keyword, rest in instructions():
        if keyword == "COPY" and not rest.startswith("--from"):
            *sources, _ = rest.split()
            for source in sources:
                assert (ROOT / source).exists(), source
                assert not any(fnmatch.fnmatch(source, pattern) for pattern in ignored), source


def test_the_image_model_dir_is_where_perception_looks(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GUARDAD_MODELS_DIR", IMAGE_MODELS)
    assert models.default_model_path() == Path(IMAGE_MODELS) / "centernet.onnx"
    assert f"COPY --from=build {IMAGE_MODELS} {IMAGE_MODELS}" in DOCKERFILE


def test_env_names_sanity() -> None:
    from services.logic.settings import LogicSettings
    from services.perception.settings import PerceptionSettings

    assert {"GUARDAD_LOGIC_N", "GUARDAD_LOGIC_K", "GUARDAD_LOGIC_STORE"} <= env_names(LogicSettings)
    assert "GUARDAD_PERCEPTION_CAMERA__HFOV_DEG" in env_names(PerceptionSettings)
    assert len(GUARDAD_SERVICES) == 4


def test_remote_env_names() -> None:
    """The gateway's remote-mode names: real GatewaySettings fields once remote mode lands; until then exactly
    the four documented ones are accepted (helpers.REMOTE_GATEWAY_ENV) and nothing else."""
    from services.gateway.settings import GatewaySettings

    names = env_names(GatewaySettings)
    if gateway_has_remote_settings():
        assert names >= REMOTE
    else:
        assert not (REMOTE & names), (
            f"only part of remote mode is in GatewaySettings: {sorted(REMOTE & names)}"
        )
