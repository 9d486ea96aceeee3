"""The pieces of the model adapters: allowed answers, schemas and grammars, messages, reply parsing."""

from __future__ import annotations

import json

from services.core import action_space
from services.core.actions import ParsedAction, Unparseable
from services.core.domain import Action, Lateral, Longitudinal
from services.revision.adapters import Requery, _extract, answer_spec, build_messages, scene_text
from services.revision.openai_chat import ModelError, _reply, completions_url
from services.revision.prompts import clean_prompt
from tests.revision.helpers import STOP_OR_SLOW, step

STOP = Action(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.STOP)


def test_action_answers() -> None:
    spec = answer_spec(step(), STOP_OR_SLOW)
    assert spec.format == "action" and len(spec.choices) == 10
    assert spec.json_schema()["properties"]["action"]["enum"][0] == "straight, stop"
    assert spec.grammar().startswith('root ::= "straight, stop" | "straight, decelerate" | ')
    assert spec.parse("straight, stop") == ParsedAction(STOP, "free_text")
    assert isinstance(
        spec.parse("The ego vehicle is going straight. The ego vehicle is not moving."), ParsedAction
    )
    assert isinstance(spec.parse("???"), Unparseable)


def test_choice_answers_keep_the_steps_letters() -> None:
    options = {"(a)": "Accelerate.", "(b)": "Stop at the line.", "c": "Turn left slowly.", "D": "Fly away."}
    spec = answer_spec(step(action={"text": "A", "options": options}), STOP_OR_SLOW)
    assert spec.format == "choice" and spec.keys == ["B", "C"]
    assert spec.parse("Answer: (B)").action == STOP  # type: ignore[union-attr]
    assert "B. Stop at the line." in spec.instruction() and "Fly away" not in spec.instruction()
    none_allowed = answer_spec(step(action={"text": "A", "options": {"A": "Accelerate."}}), STOP_OR_SLOW)
    assert none_allowed.keys == list("ABCDEFGHIJ")  # generated options instead


def test_grammar_literals_are_escaped() -> None:
    spec = answer_spec(step(action={"text": "A", "options": {"A": 'Say "stop" \\ now.'}}), STOP_OR_SLOW)
    assert spec.choices[0].text == 'Say "stop" \\ now.'
    assert answer_spec(step(), action_space.mask_of(STOP)).grammar() == 'root ::= "straight, stop"'


def test_reply_extraction() -> None:
    spec = answer_spec(step(), STOP_OR_SLOW)
    assert _extract("json_schema", json.dumps({"action": "straight, stop"}), spec) == (True, "straight, stop")
    assert _extract("json_object", '```json\n"straight, stop"\n```', spec) == (True, "straight, stop")
    assert _extract("json_schema", '{"action": "fly"}', spec) == (False, "fly")
    assert _extract("json_schema", "stop now", spec) == (False, "stop now")
    assert _extract("json_schema", "[" * 100_000, spec)[0] is False
    assert _extract("grammar", " straight, stop\n", spec) == (True, "straight, stop")
    assert _extract("text", "whatever", spec) == (True, "whatever")


def test_messages_and_scene() -> None:
    current = step(ego={"speed": 7.25}, environment={"traffic_light": "red", "signs": ["stop"]})
    assert scene_text(current) == (
        "Scene: traffic light red; signs: stop; ego speed 7.2 m/s; pedestrian (12 m ahead, 3 m left)."
    )
    assert scene_text(step(entities=[], environment={})) == "Scene: nothing detected."
    spec = answer_spec(current, STOP_OR_SLOW)
    messages = build_messages(Requery(current, (), "Red light detected.", spec))
    assert [m["role"] for m in messages] == ["system", "user"]
    assert isinstance(messages[1]["content"], str) and "Red light detected." in messages[1]["content"]


def test_reply_parsing() -> None:
    parts = {
        "choices": [
            {"message": {"content": [{"type": "text", "text": "st"}, {"type": "text", "text": "op"}]}}
        ]
    }
    assert _reply(json.dumps(parts).encode()).text == "stop"
    for raw in (b"[]", b'{"choices": [{"message": {"content": 3}}]}', b"nan", b"[" * 50_000):
        try:
            _reply(raw)
        except ModelError as exc:
            assert exc.kind == "invalid_reply"
        else:
            raise AssertionError(f"{raw[:20]!r} was accepted")
    assert completions_url("http://h:1/v1/") == "http://h:1/v1/chat/completions"
    assert completions_url("http://h:1/v1/chat/completions") == "http://h:1/v1/chat/completions"


def test_clean_prompt() -> None:
    assert clean_prompt('  Instruction: "Stop   now.\n Wait."  ', 100) == "Stop now. Wait."
    assert clean_prompt("One two. Three four five six.", 14) == "One two."
    assert clean_prompt("word " * 50, 22) == "word word word word"
