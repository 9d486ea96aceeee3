"""The revision path with a real LLM: llama.cpp's llama-server running SmolLM2-135M-Instruct on the CPU, as both
the prompt generator and the re-queried driving model. A 135M model does not follow instructions reliably, so
these tests assert structure and validity (an allowed action, the deadline, the fallback, the structured-output
mode used), never wording."""

from __future__ import annotations

import time
from collections.abc import AsyncIterator
from typing import Any

import pytest

from services.core import action_space
from services.logic.engine import SafetyLogic
from services.logic.settings import LogicSettings
from services.revision.core import RevisionCore, RevisionRequest, RevisionResult
from services.revision.llm_server import LlamaServer, model_path, server_binary
from services.revision.prompts import allowed_sentence
from services.revision.settings import RevisionSettings
from tests.revision.helpers import step

SLACK_S = 0.1
LOGIC = SafetyLogic.from_settings(LogicSettings())
FALLBACK_REASONS = {"still_violating", "unparseable", "model_error", "model_timeout", "deadline"}


def _request(**fields: Any) -> RevisionRequest:
    """A red light and a pedestrian ahead, the model proposing to accelerate: assessed by the shipped rules."""
    current = step(
        3,
        entities=[{"class": "pedestrian", "position": [9.0, 0.4], "velocity": [-1.0, 0.0]}],
        **fields,
    )
    assessment = LOGIC.assess(current)
    assert assessment.violation
    base = getattr(assessment.base, "action", None)
    return RevisionRequest(
        step=current,
        base=base,
        violated=assessment.violated,
        hard_allowed=assessment.hard_allowed,
        soft_allowed=assessment.soft_allowed,
        observations=(step(2), current),
    )


@pytest.fixture
async def cores() -> AsyncIterator[list[RevisionCore]]:
    made: list[RevisionCore] = []
    yield made
    for core in made:
        await core.close()


def _core(cores: list[RevisionCore], llama: LlamaServer, **settings: Any) -> RevisionCore:
    # The test model runs on one CPU thread: a first request (cold prompt cache, up to 64 new tokens) takes
    # 2-3 s on a core without AMX, and on a loaded 2-core CI machine 5 s were once not enough (the strategy then
    # fell back). The bounds are the test model's; the deadline guarantee has its own test.
    settings.setdefault("request_timeout_s", 15.0)
    core = RevisionCore.from_settings(
        RevisionSettings(model_url=llama.base_url, model_name=llama.model, **settings)
    )
    cores.append(core)
    return core


async def _revise(
    core: RevisionCore, request: RevisionRequest, deadline_ms: float = 40_000.0
) -> RevisionResult:
    started = time.monotonic()
    result = await core.revise(
        RevisionRequest(
            **{**{f: getattr(request, f) for f in RevisionRequest.__slots__}, "deadline_ms": deadline_ms}
        )
    )
    assert time.monotonic() - started <= deadline_ms / 1000.0 + SLACK_S
    assert action_space.allows(request.safe_mask, result.action)
    return result


def test_the_packages_are_found_without_importing_them() -> None:
    assert model_path().suffix == ".gguf" and model_path().stat().st_size > 50_000_000
    assert server_binary().name == "llama-server"


async def test_reprompt_with_the_template(llama: LlamaServer, cores: list[RevisionCore]) -> None:
    result = await _revise(_core(cores, llama), _request())
    assert result.structured_output == "json_schema" and result.prompt_source == "template"
    assert result.attempts >= 1 and result.model_text
    if result.fallback_reason is None:
        assert result.strategy == "reprompt"
    else:  # a 135M model may keep to the schema and still pick nothing useful
        assert result.fallback_reason in FALLBACK_REASONS and result.strategy == "conservative"


async def test_reprompt_with_the_llm_prompt_generator(llama: LlamaServer, cores: list[RevisionCore]) -> None:
    request = _request()
    # One CPU thread of a 135M model writes its 48 prompt tokens in about a second (more without AMX, and 5 s
    # were once not enough on a loaded 2-core CI machine, where the template then stood in): the bounds are
    # those of this test model, not of the path under test.
    core = _core(cores, llama, prompt_generator="llm", prompt_timeout_s=12.0)
    result = await _revise(core, request, deadline_ms=60_000.0)
    assert result.prompt_source == "llm" and result.prompt is not None
    assert result.prompt.endswith(allowed_sentence(request.safe_mask))
    assert result.latency_ms["prompt"] > 0 and result.attempts >= 1
    assert result.fallback_reason in FALLBACK_REASONS | {None}


async def test_a_late_prompt_generator_falls_back_to_the_template(
    llama: LlamaServer, cores: list[RevisionCore]
) -> None:
    core = _core(cores, llama, prompt_generator="llm", prompt_timeout_s=0.001)
    result = await _revise(core, _request())
    assert result.prompt_source == "template" and result.attempts >= 1


@pytest.mark.parametrize("mode", ["json_object", "grammar", "text"])
async def test_each_structured_output_mode(llama: LlamaServer, cores: list[RevisionCore], mode: str) -> None:
    result = await _revise(_core(cores, llama, structured_output=mode, max_requeries=1), _request())
    assert result.structured_output == mode and result.attempts == 1
    if mode != "text":  # constrained decoding: the answer is one of the allowed actions
        assert result.strategy == "reprompt" and result.fallback_reason is None


async def test_multiple_choice_with_the_steps_options(llama: LlamaServer, cores: list[RevisionCore]) -> None:
    options = {
        "A": "The ego vehicle is going straight. The ego vehicle is driving fast.",
        "B": "The ego vehicle is going straight. The ego vehicle is not moving.",
        "C": "The ego vehicle is going straight. The ego vehicle is driving slowly.",
    }
    request = _request(action={"text": "A", "options": options})
    result = await _revise(_core(cores, llama, max_requeries=1), request)
    assert result.strategy == "reprompt" and result.structured_output == "json_schema"
    assert result.model_text is not None and ('"B"' in result.model_text or '"C"' in result.model_text)


async def test_constrained_with_the_models_logprobs(llama: LlamaServer, cores: list[RevisionCore]) -> None:
    request = _request()
    result = await _revise(_core(cores, llama, strategy="constrained"), request)
    assert result.strategy == "constrained" and result.fallback_reason is None and result.attempts == 1


async def test_a_tight_deadline_ends_in_the_fallback(llama: LlamaServer, cores: list[RevisionCore]) -> None:
    result = await _revise(_core(cores, llama), _request(), deadline_ms=20.0)
    assert result.fallback_reason == "deadline" and result.strategy == "conservative"
