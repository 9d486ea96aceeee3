"""Model adapters: how the driving model is re-queried and how its answer becomes an action.

The re-query sends the last k observations (text-only now; images as data URLs once steps carry frames, see
:data:`ImageProvider`) and then ``T_t ⊕ p_t``: the step's own query followed by the revision prompt and the
allowed answers. Two answer forms:

- ``action``: the model names one of the allowed actions (``"straight, stop"``);
- ``choice``: DriveLM-style multiple choice: lettered options, only the allowed ones offered (the step's own
  options when it carries them and some are allowed), answered with a letter.

Where the endpoint supports structured output, the answer is constrained to the allowed set so the model picks
the best safe action: a JSON schema enum (``response_format: json_schema``), else ``json_object`` with the
schema, else a llama.cpp GBNF ``grammar``, else plain text. Servers differ, so in ``auto`` mode the adapter steps
down this ladder when a request is refused (HTTP 4xx) or the constraint is ignored (a non-conforming answer),
and remembers per endpoint which mode worked. Whatever the mode, the answer is parsed with
:func:`services.core.actions.parse_text` and checked again by the revision core: the constraint is an aid,
never the guarantee.
"""

from __future__ import annotations

import asyncio
import base64
import json
import re
import string
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from services.core import action_space
from services.core.actions import ParsedAction, Unparseable, parse_action, parse_text, render_behaviour
from services.core.domain import VRU_CLASSES, Action, Step
from services.revision.openai_chat import ChatEndpoint, Message, ModelError, RequestRejected
from services.revision.settings import AnswerFormat, RevisionSettings

Mode = Literal["json_schema", "json_object", "grammar", "text"]
LADDER: tuple[Mode, ...] = ("json_schema", "json_object", "grammar", "text")

SYSTEM_PROMPT = (
    "You are the driving model of an autonomous vehicle. Given the scene and the question, choose the ego "
    "vehicle's next action."
)
DEFAULT_QUERY = "What should the ego vehicle do next?"

MAX_ENTITIES_DESCRIBED = 12
MAX_ECHO_CHARS = 500  # a rejected answer is echoed back to the model at most this long
_LETTERS = string.ascii_uppercase

ImageProvider = Callable[[Step], Sequence[str]]
"""The images to send with an observation, as URLs (``data:image/jpeg;base64,...``). Steps do not carry frames
yet, so the default sends none; a provider that looks frames up (e.g. by session and seq) plugs in here."""


def no_images(step: Step) -> Sequence[str]:
    return ()


def data_url(image: bytes, mime: str = "image/jpeg") -> str:
    """An image as a data URL, the form OpenAI-compatible vision endpoints accept in ``image_url``."""
    return f"data:{mime};base64,{base64.b64encode(image).decode('ascii')}"


# --- the allowed answers ------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Choice:
    key: str
    """What the model answers: a letter (choice) or the action's name (action)."""
    action: Action
    text: str
    """What the model is shown for it."""


@dataclass(frozen=True, slots=True)
class AnswerSpec:
    """The allowed answers of one re-query, and how to ask for and read them."""

    format: Literal["action", "choice"]
    choices: tuple[Choice, ...]
    options: dict[str, str] | None = None  # letter -> text, for parse_text in the choice format
    by_key: dict[str, Action] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "by_key", {c.key: c.action for c in self.choices})

    @property
    def keys(self) -> list[str]:
        return [c.key for c in self.choices]

    def instruction(self) -> str:
        if self.format == "choice":
            lines = "\n".join(f"{c.key}. {c.text}" for c in self.choices)
            return f"Options:\n{lines}\nAnswer with the letter of one option."
        names = "; ".join(self.keys)
        return f"Allowed actions: {names}.\nAnswer with exactly one allowed action."

    def json_schema(self) -> dict[str, Any]:
        # An object at the root: hosted APIs require it for structured output.
        return {
            "type": "object",
            "properties": {"action": {"type": "string", "enum": self.keys}},
            "required": ["action"],
            "additionalProperties": False,
        }

    def grammar(self) -> str:
        """A GBNF grammar (llama.cpp) whose only sentences are the keys."""
        return "root ::= " + " | ".join(_gbnf_literal(k) for k in self.keys)

    def parse(self, value: str) -> ParsedAction | Unparseable:
        exact = self.by_key.get(value.strip())
        if exact is not None:
            return ParsedAction(exact, "option" if self.format == "choice" else "free_text")
        return parse_text(value, self.options)


def _gbnf_literal(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def answer_spec(step: Step, mask: int, answer_format: AnswerFormat = "auto") -> AnswerSpec:
    """The allowed answers for ``mask`` in the requested form (``auto``: choice when the step has options)."""
    allowed = action_space.actions_in(mask)
    if not allowed:
        raise ValueError("no action is allowed")
    fmt = answer_format
    if fmt == "auto":
        fmt = "choice" if step.action.options else "action"
    if fmt == "action":
        return AnswerSpec("action", tuple(Choice(a.describe(), a, a.describe()) for a in allowed))
    own = _allowed_step_options(step, mask)
    if own:
        return AnswerSpec("choice", tuple(own), {c.key: c.text for c in own})
    choices = tuple(Choice(_LETTERS[i], a, render_behaviour(a)) for i, a in enumerate(allowed))
    return AnswerSpec("choice", choices, {c.key: c.text for c in choices})


def _allowed_step_options(step: Step, mask: int) -> list[Choice]:
    """The step's own multiple-choice options whose behaviour is allowed (letters kept as the step has them)."""
    out: list[Choice] = []
    for key, text in (step.action.options or {}).items():
        letter = re.sub(r"[\s()\[\].:]+", "", key).upper()
        if not letter or len(letter) > 2:
            continue
        parsed = parse_text(text)
        if isinstance(parsed, ParsedAction) and action_space.allows(mask, parsed.action):
            out.append(Choice(letter, parsed.action, text.strip()))
    return out


# --- messages -----------------------------------------------------------------------------------------------
def scene_text(step: Step) -> str:
    """The step's scene in words, for text-only models (a vision model also gets the frame)."""
    parts: list[str] = []
    light = step.environment.traffic_light.value
    if light != "none":
        parts.append(f"traffic light {light.replace('_', ' ')}")
    if step.environment.signs:
        parts.append("signs: " + ", ".join(s.value.replace("_", " ") for s in step.environment.signs))
    if step.ego.speed is not None:
        parts.append(f"ego speed {step.ego.speed:.1f} m/s")
    entities = sorted(
        step.entities,
        key=lambda e: (e.cls not in VRU_CLASSES, abs(e.position[0]) if e.position else float("inf")),
    )
    for e in entities[:MAX_ENTITIES_DESCRIBED]:
        where = []
        if e.region is not None:
            where.append(e.region.value.replace("_", " "))
        if e.position is not None:
            where.append(f"{e.position[0]:.0f} m ahead, {e.position[1]:.0f} m left")
        parts.append(f"{e.cls.value}" + (f" ({', '.join(where)})" if where else ""))
    if len(entities) > MAX_ENTITIES_DESCRIBED:
        parts.append(f"{len(entities) - MAX_ENTITIES_DESCRIBED} more participants")
    return "Scene: " + ("; ".join(parts) if parts else "nothing detected") + "."


def _answer_text(step: Step) -> str | None:
    if step.action.text:
        return step.action.text[:MAX_ECHO_CHARS]
    parsed = parse_action(step.action)
    return parsed.action.describe() if isinstance(parsed, ParsedAction) else None


def _user(text: str, images: Sequence[str]) -> Message:
    if not images:
        return {"role": "user", "content": text}
    parts: list[dict[str, Any]] = [{"type": "image_url", "image_url": {"url": url}} for url in images]
    return {"role": "user", "content": [*parts, {"type": "text", "text": text}]}


@dataclass(frozen=True, slots=True)
class Rejected:
    """An earlier answer of this revision that was not accepted, and why (told to the model)."""

    text: str
    why: str


@dataclass(frozen=True, slots=True)
class Requery:
    """Everything a re-query is built from."""

    step: Step
    observations: tuple[Step, ...]  # earlier observations, oldest first (the current step excluded)
    prompt: str
    spec: AnswerSpec
    rejected: tuple[Rejected, ...] = ()


def build_messages(requery: Requery, images: ImageProvider = no_images) -> list[Message]:
    """System prompt, the earlier observations with the model's answers, then ``T_t ⊕ p_t`` and follow-ups."""
    messages: list[Message] = [{"role": "system", "content": SYSTEM_PROMPT}]
    for obs in requery.observations:
        question = obs.query or DEFAULT_QUERY
        messages.append(
            _user(f"Earlier observation (t={obs.timestamp:g} s). {scene_text(obs)}\n{question}", images(obs))
        )
        answer = _answer_text(obs)
        if answer:
            messages.append({"role": "assistant", "content": answer})
    step = requery.step
    query = step.query or DEFAULT_QUERY
    messages.append(
        _user(
            f"{scene_text(step)}\n{query}\n\n{requery.prompt}\n\n{requery.spec.instruction()}", images(step)
        )
    )
    for r in requery.rejected:
        messages.append({"role": "assistant", "content": r.text[:MAX_ECHO_CHARS] or "(no answer)"})
        messages.append(
            {"role": "user", "content": f"That answer is not allowed: {r.why}\n{requery.spec.instruction()}"}
        )
    return messages


# --- the adapter --------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ModelAnswer:
    text: str
    parsed: ParsedAction | Unparseable
    mode: Mode
    conforming: bool
    """The answer kept to the structured-output constraint (always True in text mode)."""


class DrivingModel(Protocol):
    """What the revision core needs from the driving model."""

    async def ask(self, requery: Requery, *, deadline: float) -> ModelAnswer:
        """One answer to the re-query, before ``deadline`` (event-loop time); raises :class:`ModelError`."""
        ...

    async def score(self, requery: Requery, *, deadline: float) -> dict[int, float]:
        """Log-probabilities of the allowed actions (action index -> score), where the endpoint gives them."""
        ...

    async def close(self) -> None: ...


class ChatModelAdapter:
    """The driving model behind an OpenAI-compatible chat-completions endpoint."""

    def __init__(
        self, endpoint: ChatEndpoint, settings: RevisionSettings, *, images: ImageProvider = no_images
    ) -> None:
        self.endpoint = endpoint
        self.settings = settings
        self.images = images
        self._modes: dict[tuple[str, str], int] = {}  # endpoint -> index in LADDER of the mode that works

    @classmethod
    def from_settings(
        cls, settings: RevisionSettings, *, images: ImageProvider = no_images
    ) -> ChatModelAdapter:
        key = settings.api_key.get_secret_value() if settings.api_key is not None else None
        return cls(ChatEndpoint(settings.model_url, settings.model_name, key), settings, images=images)

    def mode(self) -> Mode:
        """The structured-output mode the next request will try first."""
        if self.settings.structured_output != "auto":
            return self.settings.structured_output
        return LADDER[self._modes.get(self.endpoint.key, 0)]

    def _timeout(self, deadline: float) -> float:
        return min(self.settings.request_timeout_s, deadline - asyncio.get_running_loop().time())

    async def ask(self, requery: Requery, *, deadline: float) -> ModelAnswer:
        messages = build_messages(requery, self.images)
        spec = requery.spec
        auto = self.settings.structured_output == "auto"
        first = LADDER.index(self.mode())
        last = len(LADDER) - 1 if auto else first
        for i in range(first, last + 1):
            mode = LADDER[i]
            try:
                reply = await self.endpoint.complete(
                    _with_json_hint(messages, spec) if mode in ("json_schema", "json_object") else messages,
                    timeout_s=self._timeout(deadline),
                    max_tokens=self.settings.max_tokens,
                    temperature=self.settings.temperature,
                    extra=_constraint(mode, spec),
                )
            except RequestRejected:
                if i < last:
                    continue  # the server may not support this mode: try the next one down
                raise
            conforming, value = _extract(mode, reply.text, spec)
            if auto:
                # Remember what worked; a constraint the server silently ignored is not tried again.
                self._modes[self.endpoint.key] = i if conforming or i == last else i + 1
            return ModelAnswer(reply.text, spec.parse(value), mode, conforming)
        raise AssertionError("unreachable")

    async def score(self, requery: Requery, *, deadline: float) -> dict[int, float]:
        """One forced-choice token with its top log-probabilities; each allowed option letter's logprob scores
        its action (letters the model gave no probability are left out)."""
        choice = requery.spec
        if choice.format != "choice":
            mask = action_space.mask_of(*(c.action for c in choice.choices))
            choice = answer_spec(requery.step, mask, "choice")
        messages = build_messages(
            Requery(requery.step, requery.observations, requery.prompt, choice, requery.rejected), self.images
        )
        reply = await self.endpoint.complete(
            messages,
            timeout_s=self._timeout(deadline),
            max_tokens=1,
            temperature=0.0,
            extra={"logprobs": True, "top_logprobs": 20},
        )
        scores: dict[int, float] = {}
        for token, logprob in (reply.top_logprobs[0] if reply.top_logprobs else {}).items():
            action = choice.by_key.get(token.strip().strip("(").upper())
            if action is not None:
                scores[action.index] = max(logprob, scores.get(action.index, float("-inf")))
        return scores

    async def close(self) -> None:
        await self.endpoint.close()


def _with_json_hint(messages: list[Message], spec: AnswerSpec) -> list[Message]:
    """The messages with the JSON form of the answer shown: a model that sees the compact form answers in it
    (under a schema-derived grammar a small model otherwise pads the object with newlines, costing tokens)."""
    placeholder = "<letter>" if spec.format == "choice" else "<allowed action>"
    hint = f'\nReply with JSON only, e.g. {{"action": "{placeholder}"}}'
    last = dict(messages[-1])
    content = last["content"]
    if isinstance(content, str):
        last["content"] = content + hint
    else:
        last["content"] = [*content[:-1], {"type": "text", "text": content[-1]["text"] + hint}]
    return [*messages[:-1], last]


def _constraint(mode: Mode, spec: AnswerSpec) -> dict[str, Any]:
    if mode == "json_schema":
        return {
            "response_format": {
                "type": "json_schema",
                "json_schema": {"name": "action", "strict": True, "schema": spec.json_schema()},
            }
        }
    if mode == "json_object":
        return {"response_format": {"type": "json_object", "schema": spec.json_schema()}}
    if mode == "grammar":
        return {"grammar": spec.grammar()}
    return {}


_FENCE = re.compile(r"^```(?:json)?\s*(.*?)\s*```$", re.DOTALL)


def _extract(mode: Mode, text: str, spec: AnswerSpec) -> tuple[bool, str]:
    """Whether the reply kept to the constraint, and the answer value to parse."""
    stripped = text.strip()
    if mode == "text":
        return True, stripped
    if mode == "grammar":
        return stripped in spec.by_key, stripped
    fenced = _FENCE.match(stripped)
    try:
        data = json.loads(fenced.group(1) if fenced else stripped)
    except (ValueError, RecursionError):
        return False, stripped
    value = data.get("action") if isinstance(data, dict) else data
    if isinstance(value, str):
        return value in spec.by_key, value
    return False, stripped


__all__ = [
    "LADDER",
    "AnswerSpec",
    "ChatModelAdapter",
    "Choice",
    "DrivingModel",
    "ImageProvider",
    "ModelAnswer",
    "ModelError",
    "Mode",
    "Rejected",
    "Requery",
    "answer_spec",
    "build_messages",
    "data_url",
    "no_images",
    "scene_text",
]
