"""Fixtures of the revision tests: a real LLM (llama.cpp's llama-server with SmolLM2-135M, started once per
test session; used for both the prompt generator and the re-queried model) and an adversarial fake
OpenAI-compatible server (see fake_openai.py)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from services.revision.llm_server import LlamaServer


@pytest.fixture(scope="session")
def llama() -> Iterator[LlamaServer]:
    with LlamaServer() as server:
        yield server
