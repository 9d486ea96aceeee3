"""Prompt generators G(Zhat_t): the violated constraints and the allowed set -> the revision prompt p_t.

- :class:`TemplatePromptGenerator` (default): :func:`services.core.template.verbalize`, deterministic, µs.
- :class:`LLMPromptGenerator`: an LLM behind an OpenAI-compatible endpoint writes the instruction, followed by
  the template's sentence naming the allowed actions (so p_t states the allowed set correctly whatever the LLM
  wrote); on an error, a timeout or an empty answer the template's prompt is used instead (reason recorded).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

from services.core import action_space
from services.core.domain import ViolatedConstraint
from services.core.template import verbalize
from services.revision.openai_chat import ChatEndpoint, ModelError
from services.revision.settings import RevisionSettings

log = logging.getLogger(__name__)

PromptSource = Literal["template", "llm"]

GENERATOR_SYSTEM = (
    "You help a driving model correct an unsafe action. Write one or two short sentences for it: what the "
    "hazard is and which actions are allowed. Write only the instruction."
)


@dataclass(frozen=True, slots=True)
class GeneratedPrompt:
    text: str
    source: PromptSource
    fallback_reason: str | None = None
    """Why the LLM's prompt was not used ('timeout', 'model_error', 'empty'); None when it was."""


class PromptGenerator(Protocol):
    async def generate(
        self,
        violated: Sequence[ViolatedConstraint],
        safe_mask: int,
        *,
        unparseable: str | None = None,
        timeout_s: float,
    ) -> GeneratedPrompt: ...

    async def close(self) -> None: ...


class TemplatePromptGenerator:
    """The deterministic per-constraint template."""

    async def generate(
        self,
        violated: Sequence[ViolatedConstraint],
        safe_mask: int,
        *,
        unparseable: str | None = None,
        timeout_s: float = 0.0,
    ) -> GeneratedPrompt:
        return GeneratedPrompt(verbalize(violated, safe_mask, unparseable=unparseable), "template")

    async def close(self) -> None:
        return None


_SPACE = re.compile(r"\s+")


def clean_prompt(text: str, max_chars: int) -> str:
    """One line, no wrapping quotes or labels, at most ``max_chars`` (cut at a sentence or word end)."""
    out = _SPACE.sub(" ", text).strip()
    out = re.sub(r"^(?:instruction|prompt)\s*:\s*", "", out, flags=re.IGNORECASE)
    out = out.strip().strip("\"'`").strip()
    if len(out) <= max_chars:
        return out
    cut = out[:max_chars]
    end = max(cut.rfind(". "), cut.rfind("! "), cut.rfind("? "))
    if end >= max_chars // 3:
        return cut[: end + 1]
    space = cut.rfind(" ")
    return cut[:space] if space > 0 else cut


def _complete_sentences(text: str) -> str:
    """A reply cut off by the token limit, back to its last complete sentence (all of it when none is)."""
    end = max(text.rfind(". "), text.rfind("! "), text.rfind("? "))
    if text.endswith((".", "!", "?")):
        return text
    return text[: end + 1] if end > 0 else text


def allowed_sentence(safe_mask: int) -> str:
    return f"Only actions that {action_space.describe(safe_mask)} are allowed."


class LLMPromptGenerator:
    """An LLM writes p_t from the violated constraints; the template is the fallback."""

    def __init__(self, endpoint: ChatEndpoint, settings: RevisionSettings) -> None:
        self.endpoint = endpoint
        self.settings = settings
        self._template = TemplatePromptGenerator()

    @classmethod
    def from_settings(cls, settings: RevisionSettings) -> LLMPromptGenerator:
        url, model, key = settings.prompt_endpoint()
        secret = key.get_secret_value() if key is not None else None
        return cls(ChatEndpoint(url, model, secret), settings)

    async def generate(
        self,
        violated: Sequence[ViolatedConstraint],
        safe_mask: int,
        *,
        unparseable: str | None = None,
        timeout_s: float,
    ) -> GeneratedPrompt:
        lines = [
            f"- {v.constraint} ({'hard' if v.hard else 'soft'}, p={v.probability:.2f}): {v.reason}"
            for v in violated
        ]
        if unparseable is not None:
            lines.append(f"- the model's previous answer could not be understood: {unparseable}")
        user = (
            "Violated safety constraints:\n"
            + ("\n".join(lines) if lines else "- (none named)")
            + f"\nAllowed actions: {action_space.describe(safe_mask)}.\nInstruction:"
        )
        reason: str
        try:
            reply = await self.endpoint.complete(
                [{"role": "system", "content": GENERATOR_SYSTEM}, {"role": "user", "content": user}],
                timeout_s=min(timeout_s, self.settings.prompt_timeout_s),
                max_tokens=self.settings.prompt_max_tokens,
                temperature=0.0,
            )
        except ModelError as exc:
            reason = "timeout" if exc.kind == "timeout" else "model_error"
            log.info("LLM prompt generator failed (%s); using the template", exc.message)
        else:
            text = clean_prompt(reply.text, self.settings.prompt_max_chars)
            if reply.finish_reason == "length":
                text = _complete_sentences(text)
            if text:
                # The allowed set is stated by the template's sentence, whatever the LLM wrote about it.
                return GeneratedPrompt(f"{text} {allowed_sentence(safe_mask)}", "llm")
            reason = "empty"
        fallback = await self._template.generate(violated, safe_mask, unparseable=unparseable)
        return GeneratedPrompt(fallback.text, "template", reason)

    async def close(self) -> None:
        await self.endpoint.close()
