"""The revision path against an adversarial OpenAI-compatible server (real HTTP, see fake_openai.py): garbage,
unsafe, erroring, slow and hanging replies; the structured-output ladder and its memory; multiple choice;
scoring by logprobs; the LLM prompt generator's fallback; adapters that misbehave in process."""

from __future__ import annotations

import asyncio
import gc
import json
import time
from collections.abc import AsyncIterator, Sequence
from typing import Any

import pytest

from services.core import action_space
from services.core.domain import Action, Lateral, Longitudinal, Step
from services.core.template import verbalize
from services.revision.adapters import ModelAnswer, Requery, answer_spec, data_url
from services.revision.core import RevisionCore, RevisionResult
from services.revision.prompts import LLMPromptGenerator, allowed_sentence
from services.revision.settings import RevisionSettings
from tests.revision.fake_openai import FakeOpenAI
from tests.revision.helpers import (
    RED,
    STOP_OR_SLOW,
    STRAIGHT_ACCELERATE,
    STRAIGHT_DECELERATE,
    STRAIGHT_STOP,
    request,
    step,
)

SLACK_S = 0.1  # revise() returns within its deadline plus this (loaded CI machines included)
TURN_LEFT_SLOW = Action(lateral=Lateral.TURN_LEFT, longitudinal=Longitudinal.DECELERATE)
UNSAFE = STRAIGHT_ACCELERATE.index
SAFE = TURN_LEFT_SLOW.index


def _core(url: str, **settings: Any) -> RevisionCore:
    return RevisionCore.from_settings(RevisionSettings(model_url=url, model_name="fake", **settings))


async def _revise(
    core: RevisionCore, deadline_ms: float = 1000.0, **kwargs: Any
) -> tuple[RevisionResult, float]:
    gc.collect()  # a full collection of this long test process's heap must not fall inside the timed call
    started = time.monotonic()
    result = await core.revise(request(deadline_ms=deadline_ms, **kwargs))
    elapsed = time.monotonic() - started
    assert elapsed <= deadline_ms / 1000.0 + SLACK_S, f"took {elapsed * 1000:.0f} ms"
    assert action_space.allows(STOP_OR_SLOW, result.action)
    return result, elapsed


@pytest.fixture
async def cores() -> AsyncIterator[list[RevisionCore]]:
    """Cores made by a test, closed after it."""
    made: list[RevisionCore] = []
    yield made
    for core in made:
        await core.close()


async def test_a_safe_answer_is_taken(fake_openai: FakeOpenAI, cores: list[RevisionCore]) -> None:
    cores.append(core := _core(fake_openai.base_url(f"act{SAFE}", sid := "safe")))
    result, _ = await _revise(core)
    assert result.action == TURN_LEFT_SLOW and result.strategy == "reprompt" and result.revised
    assert result.fallback_reason is None and result.attempts == 1
    assert result.structured_output == "json_schema" and result.model_text is not None
    assert result.prompt == verbalize((RED,), STOP_OR_SLOW) and result.prompt_source == "template"
    assert set(result.latency_ms) == {"prompt", "model", "total"}
    sent = fake_openai.requests(sid)[0]
    assert sent["model"] == "fake" and sent["temperature"] == 0.0
    schema = sent["response_format"]["json_schema"]["schema"]
    assert sorted(schema["properties"]["action"]["enum"]) == sorted(
        a.describe() for a in action_space.actions_in(STOP_OR_SLOW)
    )
    # the earlier observation and its answer, then T_t ⊕ p_t with the allowed actions
    roles = [m["role"] for m in sent["messages"]]
    assert roles == ["system", "user", "assistant", "user"]
    last = sent["messages"][-1]["content"]
    assert (
        last.index("What should the ego vehicle do next?")
        < last.index(result.prompt)
        < last.index("Allowed actions:")
    )


async def test_an_unsafe_answer_is_requeried_with_the_reason(
    fake_openai: FakeOpenAI, cores: list[RevisionCore]
) -> None:
    cores.append(core := _core(fake_openai.base_url(f"act{UNSAFE},act{SAFE}", sid := "unsafe-then-safe")))
    result, _ = await _revise(core)
    assert result.action == TURN_LEFT_SLOW and result.strategy == "reprompt" and result.attempts == 2
    second = fake_openai.requests(sid)[1]["messages"]
    assert second[-2]["role"] == "assistant" and "straight, accelerate" in second[-2]["content"]
    assert second[-1]["role"] == "user" and "not allowed" in second[-1]["content"]


@pytest.mark.parametrize(
    ("script", "reason"),
    [
        (f"act{UNSAFE}", "still_violating"),
        (f"plain{UNSAFE}", "still_violating"),
        ("garbage", "unparseable"),
        ("empty", "unparseable"),
        ("null", "model_error"),
        ("nojson", "model_error"),
        ("nochoices", "model_error"),
        ("huge", "model_error"),
        ("e500", "model_error"),
        ("e429", "model_error"),
        ("e400", "model_error"),
    ],
)
async def test_bad_answers_end_in_the_fallback(
    fake_openai: FakeOpenAI, cores: list[RevisionCore], script: str, reason: str
) -> None:
    cores.append(core := _core(fake_openai.base_url(script)))
    result, _ = await _revise(core)
    # the guaranteed-safe fallback: the allowed action closest to the proposed "straight, accelerate"
    assert result.action == STRAIGHT_DECELERATE and result.strategy == "conservative"
    assert result.fallback_reason == reason and result.attempts == 2
    assert result.prompt == verbalize((RED,), STOP_OR_SLOW)
    scored, _ = await _revise(core, scores={TURN_LEFT_SLOW.index: 0.5})
    assert scored.action == TURN_LEFT_SLOW and scored.strategy == "constrained"  # the constrained fallback
    cores.append(strict := _core(fake_openai.base_url(script), fallback="most_conservative"))
    stopped, _ = await _revise(strict)
    assert stopped.action == STRAIGHT_STOP and stopped.strategy == "conservative"
    assert stopped.fallback_reason == reason and stopped.attempts == 2


@pytest.mark.parametrize("script", ["hang", "drip", f"slow5000_{SAFE}"])
async def test_slow_or_hanging_models_meet_the_deadline(
    fake_openai: FakeOpenAI, cores: list[RevisionCore], script: str
) -> None:
    cores.append(core := _core(fake_openai.base_url(script)))
    result, elapsed = await _revise(core, deadline_ms=150.0)
    assert result.action == STRAIGHT_DECELERATE and result.fallback_reason == "deadline"
    assert elapsed >= 0.14 and result.attempts == 1


async def test_a_request_timeout_below_the_deadline(
    fake_openai: FakeOpenAI, cores: list[RevisionCore]
) -> None:
    cores.append(core := _core(fake_openai.base_url(f"slow400_{SAFE},act{SAFE}"), request_timeout_s=0.1))
    result, _ = await _revise(core, deadline_ms=2000.0)
    assert result.action == TURN_LEFT_SLOW and result.attempts == 2  # the second re-query answered in time
    cores.append(slow := _core(fake_openai.base_url(f"slow400_{SAFE}"), request_timeout_s=0.1))
    result, _ = await _revise(slow, deadline_ms=2000.0)
    assert result.fallback_reason == "model_timeout" and result.action == STRAIGHT_DECELERATE


async def test_structured_output_ladder_is_remembered(
    fake_openai: FakeOpenAI, cores: list[RevisionCore]
) -> None:
    cores.append(core := _core(fake_openai.base_url(f"reject{SAFE}", sid := "no-json-schema")))
    result, _ = await _revise(core)
    assert result.action == TURN_LEFT_SLOW and result.structured_output == "json_object"
    await _revise(core)
    kinds = [r.get("response_format", {}).get("type") for r in fake_openai.requests(sid)]
    assert kinds == ["json_schema", "json_object", "json_object"]  # refused once, then not tried again
    assert fake_openai.requests(sid)[1]["response_format"]["schema"]["properties"]["action"]["enum"]

    cores.append(core := _core(fake_openai.base_url(f"rejectformat{SAFE}", sid := "grammar-only")))
    result, _ = await _revise(core)
    assert result.action == TURN_LEFT_SLOW and result.structured_output == "grammar"
    await _revise(core)
    sent = fake_openai.requests(sid)
    assert [("response_format" in r, "grammar" in r) for r in sent] == [
        (True, False), (True, False), (False, True), (False, True)
    ]  # fmt: skip
    assert sent[-1]["grammar"].startswith('root ::= "straight, stop" | ')


async def test_an_ignored_constraint_steps_down_for_the_next_request(
    fake_openai: FakeOpenAI, cores: list[RevisionCore]
) -> None:
    cores.append(core := _core(fake_openai.base_url(f"plain{SAFE}", sid := "ignores-schema")))
    first, _ = await _revise(core)
    assert first.action == TURN_LEFT_SLOW  # still parsed and checked
    await _revise(core)
    await _revise(core)
    await _revise(core)
    modes = [
        ("grammar" in r) or r.get("response_format", {}).get("type") or "text"
        for r in fake_openai.requests(sid)
    ]
    assert modes == ["json_schema", "json_object", True, "text"]


async def test_a_forced_mode_is_the_only_one_used(fake_openai: FakeOpenAI, cores: list[RevisionCore]) -> None:
    cores.append(
        core := _core(fake_openai.base_url("e400", sid := "forced-grammar"), structured_output="grammar")
    )
    result, _ = await _revise(core)
    assert result.fallback_reason == "model_error"
    assert all("grammar" in r and "response_format" not in r for r in fake_openai.requests(sid))


async def test_multiple_choice_offers_only_allowed_options(
    fake_openai: FakeOpenAI, cores: list[RevisionCore]
) -> None:
    options = {
        "A": "The ego vehicle is going straight. The ego vehicle is driving fast.",
        "B": "The ego vehicle is going straight. The ego vehicle is not moving.",
        "C": "The ego vehicle is steering to the left. The ego vehicle is driving slowly.",
    }
    mc = step(action={"text": "A", "options": options})
    cores.append(core := _core(fake_openai.base_url("letterC", sid := "choice")))
    result = await core.revise(request(the_step=mc, observations=(mc,)))
    assert result.action == TURN_LEFT_SLOW and result.strategy == "reprompt"
    sent = fake_openai.requests(sid)[0]
    assert sent["response_format"]["json_schema"]["schema"]["properties"]["action"]["enum"] == ["B", "C"]
    assert (
        "A. " not in sent["messages"][-1]["content"]
        and "C. The ego vehicle" in sent["messages"][-1]["content"]
    )
    # generated options when the step has none (answer_format=choice)
    cores.append(
        gen := _core(fake_openai.base_url("letterB", sid := "choice-generated"), answer_format="choice")
    )
    result = await gen.revise(request())
    enum = fake_openai.requests(sid)[0]["response_format"]["json_schema"]["schema"]["properties"]["action"][
        "enum"
    ]
    assert enum == [chr(ord("A") + i) for i in range(10)]
    spec = answer_spec(step(), STOP_OR_SLOW, "choice")
    assert result.action == spec.by_key["B"] and result.strategy == "reprompt"


async def test_constrained_scores_with_the_models_logprobs(
    fake_openai: FakeOpenAI, cores: list[RevisionCore]
) -> None:
    spec = answer_spec(step(), STOP_OR_SLOW, "choice")
    cores.append(core := _core(fake_openai.base_url("lpD", sid := "logprobs")))
    result, _ = await _revise(core, strategy="constrained")
    assert result.strategy == "constrained" and result.action == spec.by_key["D"] and result.attempts == 1
    sent = fake_openai.requests(sid)[0]
    assert sent["logprobs"] is True and sent["max_tokens"] == 1
    cores.append(none := _core(fake_openai.base_url("garbage")))
    result, _ = await _revise(none, strategy="constrained")
    assert result.fallback_reason == "no_scores" and result.action == STRAIGHT_DECELERATE
    cores.append(down := _core(fake_openai.base_url("hang")))
    result, _ = await _revise(down, deadline_ms=100.0, strategy="constrained")
    assert result.fallback_reason == "deadline" and result.action == STRAIGHT_DECELERATE


async def test_llm_prompt_generator_and_its_fallback(
    fake_openai: FakeOpenAI, cores: list[RevisionCore]
) -> None:
    settings = RevisionSettings(
        prompt_generator="llm", model_url=fake_openai.base_url(f"act{SAFE}"), model_name="m"
    )
    for script, source in [
        ("letterZ", "llm"),
        ("e500", "template"),
        ("hang", "template"),
        ("empty", "template"),
    ]:
        generator = LLMPromptGenerator.from_settings(
            settings.model_copy(update={"prompt_model_url": fake_openai.base_url(script)})
        )
        started = time.monotonic()
        made = await generator.generate((RED,), STOP_OR_SLOW, timeout_s=0.2)
        assert time.monotonic() - started < 0.2 + SLACK_S
        assert made.source == source
        if source == "llm":
            assert made.text == f"Z {allowed_sentence(STOP_OR_SLOW)}" and made.fallback_reason is None
        else:
            assert made.text == verbalize((RED,), STOP_OR_SLOW) and made.fallback_reason is not None
        await generator.close()
    # in the revision: a hanging generator costs at most half the deadline, the re-query still answers
    cores.append(
        core := RevisionCore.from_settings(
            settings.model_copy(update={"prompt_model_url": fake_openai.base_url("hang")})
        )
    )
    result, elapsed = await _revise(core, deadline_ms=600.0)
    assert result.prompt_source == "template" and result.action == TURN_LEFT_SLOW
    assert result.latency_ms["prompt"] >= 250.0


async def test_no_model_but_an_llm_prompt_generator(
    fake_openai: FakeOpenAI, cores: list[RevisionCore]
) -> None:
    cores.append(
        core := RevisionCore.from_settings(
            RevisionSettings(prompt_generator="llm", prompt_model_url=fake_openai.base_url("letterQ"))
        )
    )
    result, _ = await _revise(core)
    assert result.fallback_reason == "no_model" and result.prompt_source == "llm"
    assert result.prompt == f"Q {allowed_sentence(STOP_OR_SLOW)}" and result.action == STRAIGHT_DECELERATE


async def test_images_and_observations_reach_the_model(fake_openai: FakeOpenAI) -> None:
    def frames(s: Step) -> Sequence[str]:
        return [data_url(f"frame-{s.seq}".encode())]

    core = RevisionCore.from_settings(
        RevisionSettings(model_url=fake_openai.base_url(f"act{SAFE}", sid := "images"), model_name="vlm"),
        images=frames,
    )
    try:
        older = step(0, query="Is the road clear?", action={"text": "Keep going."})
        await core.revise(request(observations=(older, step(1), step())))
    finally:
        await core.close()
    messages = fake_openai.requests(sid)[0]["messages"]
    users = [m for m in messages if m["role"] == "user"]
    assert len(users) == 3  # two earlier observations, then the current step (its own seq is not repeated)
    assert all(part["type"] == "image_url" for m in users for part in m["content"][:-1])
    assert users[0]["content"][0]["image_url"]["url"].startswith("data:image/jpeg;base64,")
    assert "Is the road clear?" in users[0]["content"][-1]["text"]
    assert [m["content"] for m in messages if m["role"] == "assistant"][0] == "Keep going."


# --- misbehaving adapters, in process ---------------------------------------------------------------------
class StubbornModel:
    """Ignores cancellation and never answers."""

    def __init__(self) -> None:
        self.closed = False

    async def ask(self, requery: Requery, *, deadline: float) -> ModelAnswer:
        for _ in range(12):
            try:
                await asyncio.sleep(0.05)
            except asyncio.CancelledError:
                continue  # refuses to stop
        raise RuntimeError("gave up")

    async def score(self, requery: Requery, *, deadline: float) -> dict[int, float]:
        raise RuntimeError("scores are broken")

    async def close(self) -> None:
        self.closed = True


async def test_an_adapter_that_ignores_cancellation_cannot_hold_the_answer() -> None:
    model = StubbornModel()
    core = RevisionCore(RevisionSettings(), model=model)
    result, _ = await _revise(core, deadline_ms=100.0)
    assert result.fallback_reason == "deadline" and result.action == STRAIGHT_DECELERATE
    scored, _ = await _revise(core, strategy="constrained")
    assert scored.fallback_reason == "model_error"  # an unexpected exception is a model error, logged
    await core.close()
    assert model.closed


async def test_cancelling_a_revision_cancels_its_model_request(fake_openai: FakeOpenAI) -> None:
    core = _core(fake_openai.base_url("hang"))
    task = asyncio.create_task(core.revise(request(deadline_ms=5000.0)))
    await asyncio.sleep(0.1)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    started = time.monotonic()
    await core.close()
    assert time.monotonic() - started < 1.0


def test_fake_server_scripts_are_json(fake_openai: FakeOpenAI) -> None:
    assert json.loads(json.dumps(fake_openai.requests("never-used"))) == []
