"""Revision settings: the environment prefix, validation, and a docstring on every field."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from services.revision.settings import RevisionSettings


def test_defaults_and_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    defaults = RevisionSettings()
    assert defaults.strategy == "reprompt" and defaults.deadline_ms == 2000.0 and defaults.max_requeries == 2
    assert defaults.model_url == "" and defaults.prompt_generator == "template"
    monkeypatch.setenv("GUARDAD_REVISION_STRATEGY", "constrained")
    monkeypatch.setenv("GUARDAD_REVISION_MODEL_URL", "http://gpu:8000/v1")
    monkeypatch.setenv("GUARDAD_REVISION_API_KEY", "sk-secret")
    monkeypatch.setenv("GUARDAD_REVISION_DEADLINE_MS", "350")
    s = RevisionSettings()
    assert s.strategy == "constrained" and s.deadline_ms == 350.0
    assert (
        s.api_key is not None and s.api_key.get_secret_value() == "sk-secret" and "sk-secret" not in repr(s)
    )
    assert s.prompt_endpoint() == ("http://gpu:8000/v1", "default", s.api_key)
    monkeypatch.setenv("GUARDAD_REVISION_PROMPT_MODEL_URL", "http://small:8001/v1")
    monkeypatch.setenv("GUARDAD_REVISION_PROMPT_MODEL_NAME", "writer")
    assert RevisionSettings().prompt_endpoint()[:2] == ("http://small:8001/v1", "writer")
    monkeypatch.setenv("GUARDAD_REVISION_STRATEGY", "yolo")
    with pytest.raises(ValidationError):
        RevisionSettings()


def test_every_field_is_documented() -> None:
    undocumented = [name for name, f in RevisionSettings.model_fields.items() if not f.description]
    assert not undocumented
