"""The revision core: a violating (or unparseable) proposed action -> a safe action, within a deadline.

No transport code here: the REST routes and the gRPC servicer convert their wire types and call
:meth:`RevisionCore.revise`; the gateway calls it in process when δ_t = 1.

Strategies (per request, default from the settings):

- ``reprompt`` (the method): p_t = G(Zhat_t) (template or LLM), then at most ``max_requeries`` re-queries of the
  driving model with the last k observations and ``T_t ⊕ p_t``; each answer is parsed and checked against the
  allowed set, and a rejected answer is told to the model with the reason before the next re-query.
- ``conservative``: the most conservative allowed action (the "Revision" ablation).
- ``constrained``: drop the violating actions and take the highest-scoring remaining one, scored by the
  caller's ``action_scores`` or, when there are none, by the model's log-probabilities over lettered options.

The guarantee, whatever the model does (garbage, unsafe answers, slowness, hanging, errors): the final action
lies in ``hard_allowed`` — and in ``hard_allowed & soft_allowed`` when that is non-empty — and ``revise``
returns by the deadline. The fallback is computed before any model is asked, model work runs in a task that is
abandoned (cancelled) at the deadline, and every candidate is checked against the mask before it is returned.
The fallback is ``constrained`` when the request carries scores for an allowed action, else ``conservative``;
``fallback_reason`` says why it was taken:

- ``deadline``: the deadline passed before the model gave an acceptable answer;
- ``model_error``: the model endpoint failed (transport, HTTP status, malformed reply);
- ``model_timeout``: a model request took longer than ``request_timeout_s``;
- ``still_violating``: every re-query answered an action outside the allowed set;
- ``unparseable``: the last answer could not be mapped to an action;
- ``no_model``: no model endpoint is configured; the prompt is filled for the caller to re-query its model;
- ``no_scores``: ``constrained`` had no scores for any allowed action (none given, none from the model);
- ``no_allowed_action``: the hard constraints exclude every action (a rule-set contradiction): straight + stop.

Caller-side re-query: with no model configured, ``reprompt`` answers the safe fallback and the prompt; the
caller re-queries its own model with ``T_t ⊕ prompt`` and submits the answer for the same step, which the
logic checks again (:meth:`services.logic.core.LogicCore.resubmit`; strategy ``caller`` when it is allowed).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections.abc import Awaitable, Mapping
from dataclasses import dataclass
from typing import Literal, get_args

from services.core import action_space
from services.core.actions import Unparseable, parse_action
from services.core.domain import (
    ACTION_COUNT,
    ALL_ACTIONS_MASK,
    Action,
    Lateral,
    Longitudinal,
    Step,
    Strategy,
    ViolatedConstraint,
)
from services.core.errors import InvalidInput
from services.core.template import verbalize
from services.revision.adapters import (
    ChatModelAdapter,
    DrivingModel,
    ImageProvider,
    Rejected,
    Requery,
    answer_spec,
    no_images,
)
from services.revision.openai_chat import ModelError
from services.revision.prompts import LLMPromptGenerator, PromptGenerator, TemplatePromptGenerator
from services.revision.settings import RevisionSettings, RevisionStrategy

log = logging.getLogger(__name__)

FallbackReason = Literal[
    "deadline",
    "model_error",
    "model_timeout",
    "still_violating",
    "unparseable",
    "no_model",
    "no_scores",
    "no_allowed_action",
]

_STRATEGIES: tuple[str, ...] = get_args(RevisionStrategy)
EMERGENCY_ACTION = Action(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.STOP)
_ABANDONED_GRACE_S = 1.0  # close() waits this long for abandoned model calls to unwind


@dataclass(frozen=True, slots=True)
class RevisionRequest:
    """One revision: the step, the parsed proposed action and the logic's verdict on it."""

    step: Step
    """The current step (query text, action text, options)."""
    base: Action | None
    """The parsed proposed action; None if it was unparseable."""
    violated: tuple[ViolatedConstraint, ...]
    hard_allowed: int
    """Bitmask over the 5 x 4 action grid: the actions every active hard constraint allows."""
    soft_allowed: int
    """Bitmask: the actions every active soft constraint allows."""
    observations: tuple[Step, ...] = ()
    """The last k observations, oldest first, for the re-query context (the current step's seq is skipped)."""
    strategy: RevisionStrategy | None = None
    """None: the settings' default."""
    deadline_ms: float | None = None
    """None: the settings' default."""
    action_scores: Mapping[int, float] | None = None
    """Action index -> score (higher is better), for ``constrained`` and the fallback."""

    @property
    def safe_mask(self) -> int:
        """The set the final action must lie in: hard & soft where that is non-empty, else hard."""
        return action_space.safe_mask(self.hard_allowed, self.soft_allowed)


@dataclass(frozen=True, slots=True)
class RevisionResult:
    action: Action
    strategy: Strategy
    """What produced the final action: 'reprompt', 'constrained', 'conservative', 'caller', or 'none' (the
    proposed action was already allowed and is returned unchanged)."""
    prompt: str | None
    """p_t, the revision prompt (sent to the model, or for the caller to send); None when nothing was revised."""
    revised: bool
    """The final action differs from the proposed one (or the proposed one was unparseable)."""
    fallback_reason: str | None
    """Why the guaranteed-safe fallback was taken (see the module docstring); None when it was not."""
    attempts: int
    """Model requests made (re-queries, or the scoring request)."""
    model_text: str | None
    """The model's last answer, verbatim."""
    latency_ms: dict[str, float]
    """'prompt' (G), 'model' (all model requests), 'total'."""
    prompt_source: Literal["template", "llm"] | None = None
    """Which generator wrote the prompt (the template also when the LLM generator failed or was late)."""
    structured_output: str | None = None
    """Structured-output mode of the last re-query: json_schema, json_object, grammar or text."""


@dataclass(frozen=True, slots=True)
class _Plan:
    """What every path of one revision shares; computed before any model is asked."""

    request: RevisionRequest
    safe: int
    unparseable: str | None
    template: str
    fallback: Action
    fallback_strategy: Strategy


@dataclass(slots=True)
class _Progress:
    """What the model work has done so far (read when it is abandoned at the deadline)."""

    prompt: str
    prompt_source: Literal["template", "llm"] = "template"
    attempts: int = 0
    model_text: str | None = None
    mode: str | None = None
    prompt_ms: float = 0.0
    model_ms: float = 0.0


@dataclass(frozen=True, slots=True)
class _Outcome:
    action: Action | None
    strategy: Strategy
    reason: FallbackReason | None = None


class RevisionCore:
    """revise / ready / close, over a driving-model adapter and a prompt generator."""

    def __init__(
        self,
        settings: RevisionSettings | None = None,
        *,
        model: DrivingModel | None = None,
        prompt_generator: PromptGenerator | None = None,
    ) -> None:
        self.settings = settings or RevisionSettings()
        self.model = model
        self.prompts: PromptGenerator = prompt_generator or TemplatePromptGenerator()
        self._abandoned: set[asyncio.Future[_Outcome]] = set()

    @classmethod
    def from_settings(
        cls, settings: RevisionSettings | None = None, *, images: ImageProvider = no_images
    ) -> RevisionCore:
        settings = settings or RevisionSettings()
        model = ChatModelAdapter.from_settings(settings, images=images) if settings.model_url else None
        prompts: PromptGenerator = TemplatePromptGenerator()
        if settings.prompt_generator == "llm":
            if settings.prompt_endpoint()[0]:
                prompts = LLMPromptGenerator.from_settings(settings)
            else:
                log.warning(
                    "prompt_generator is 'llm' but no prompt_model_url or model_url: using the template"
                )
        return cls(settings, model=model, prompt_generator=prompts)

    # --- the API ------------------------------------------------------------------------------------------
    async def revise(self, request: RevisionRequest) -> RevisionResult:
        loop = asyncio.get_running_loop()
        started = loop.time()
        deadline_ms = request.deadline_ms if request.deadline_ms is not None else self.settings.deadline_ms
        if not (math.isfinite(deadline_ms) and deadline_ms > 0):
            raise InvalidInput(f"deadline_ms must be a positive number, got {deadline_ms}")
        deadline = started + deadline_ms / 1000.0
        plan = self._plan(request)
        base = request.base
        if plan.safe == 0:
            return self._result(plan, _Outcome(None, "conservative", "no_allowed_action"), None, started)
        if base is not None and action_space.allows(plan.safe, base):
            return RevisionResult(base, "none", None, False, None, 0, None, {"total": _since(started)})
        strategy = request.strategy or self.settings.strategy
        if strategy not in _STRATEGIES:
            raise InvalidInput(f"strategy must be one of {', '.join(_STRATEGIES)}, got {strategy!r}")
        if strategy == "conservative":
            action = action_space.most_conservative(plan.safe, base)
            return self._result(plan, _Outcome(action, "conservative"), None, started)
        if strategy == "constrained":
            scored = _best_scored(request.action_scores, plan.safe, base)
            if scored is not None:
                return self._result(plan, _Outcome(scored, "constrained"), None, started)
            if self.model is None:
                return self._result(plan, _Outcome(None, plan.fallback_strategy, "no_scores"), None, started)
            progress = _Progress(plan.template)
            return self._result(
                plan, await self._within(self._score(plan, progress, deadline), deadline), progress, started
            )
        if self.model is None and isinstance(self.prompts, TemplatePromptGenerator):
            return self._result(plan, _Outcome(None, plan.fallback_strategy, "no_model"), None, started)
        progress = _Progress(plan.template)
        outcome = await self._within(self._reprompt(plan, progress, deadline), deadline)
        return self._result(plan, outcome, progress, started)

    async def ready(self) -> bool:
        """Always ready: without a reachable model every revision still has its guaranteed-safe fallback."""
        return True

    async def dependencies(self) -> dict[str, bool]:
        """None that could stop an answer (a model endpoint that is down means the fallback)."""
        return {}

    async def close(self) -> None:
        for task in list(self._abandoned):
            task.cancel()
        if self._abandoned:
            await asyncio.wait(self._abandoned, timeout=_ABANDONED_GRACE_S)
        if self.model is not None:
            await self.model.close()
        await self.prompts.close()

    # --- the plan and the result --------------------------------------------------------------------------
    def _plan(self, request: RevisionRequest) -> _Plan:
        for name, mask in (("hard_allowed", request.hard_allowed), ("soft_allowed", request.soft_allowed)):
            if not 0 <= mask <= ALL_ACTIONS_MASK:
                raise InvalidInput(f"{name} must be a bitmask of the {ACTION_COUNT} actions, got {mask}")
        for index, score in (request.action_scores or {}).items():
            if not 0 <= index < ACTION_COUNT:
                raise InvalidInput(f"action_scores: action index {index} is outside 0..{ACTION_COUNT - 1}")
            if not math.isfinite(score):
                raise InvalidInput(f"action_scores: the score of action {index} is not a finite number")
        safe = request.safe_mask
        unparseable = None
        if request.base is None:
            parsed = parse_action(request.step.action)
            unparseable = parsed.reason if isinstance(parsed, Unparseable) else "no parsed action was given"
        if safe == 0:
            template = "The active hard constraints exclude every action. Stop."
            return _Plan(request, 0, unparseable, template, EMERGENCY_ACTION, "conservative")
        template = verbalize(request.violated, safe, unparseable=unparseable)
        scored = _best_scored(request.action_scores, safe, request.base)
        if scored is not None:
            return _Plan(request, safe, unparseable, template, scored, "constrained")
        fallback = action_space.fallback_action(safe, request.base, self.settings.fallback)
        return _Plan(request, safe, unparseable, template, fallback, "conservative")

    def _result(
        self, plan: _Plan, outcome: _Outcome, progress: _Progress | None, started: float | None
    ) -> RevisionResult:
        action, strategy, reason = outcome.action, outcome.strategy, outcome.reason
        if action is None or (plan.safe and not action_space.allows(plan.safe, action)):
            if action is not None:  # cannot happen: every path checks; kept as the last line of the guarantee
                log.error("revision produced a disallowed action %s; using the fallback", action)
                reason = reason or "still_violating"
            action, strategy = plan.fallback, plan.fallback_strategy
        latency: dict[str, float] = {}
        if progress is not None:
            latency = {"prompt": round(progress.prompt_ms, 3), "model": round(progress.model_ms, 3)}
        if started is not None:
            latency["total"] = _since(started)
        base = plan.request.base
        return RevisionResult(
            action=action,
            strategy=strategy,
            prompt=progress.prompt if progress is not None else plan.template,
            revised=base is None or action != base,
            fallback_reason=reason,
            attempts=progress.attempts if progress is not None else 0,
            model_text=progress.model_text if progress is not None else None,
            latency_ms=latency,
            prompt_source=progress.prompt_source if progress is not None else "template",
            structured_output=progress.mode if progress is not None else None,
        )

    # --- model work, bounded by the deadline ----------------------------------------------------------------
    async def _within(self, work: Awaitable[_Outcome], deadline: float) -> _Outcome:
        """The outcome of ``work``, or a 'deadline' outcome once the deadline passes (the work is cancelled and
        left to unwind on its own: an adapter that ignores cancellation cannot hold the answer back)."""
        loop = asyncio.get_running_loop()
        task = asyncio.ensure_future(work)
        try:
            remaining = deadline - loop.time()
            if remaining > 0:
                await asyncio.wait({task}, timeout=remaining)
        except BaseException:  # the revision itself was cancelled: do not leave the model work running
            task.cancel()
            raise
        if not task.done():
            task.cancel()
            self._abandoned.add(task)
            task.add_done_callback(self._reap)
            return _Outcome(None, "conservative", "deadline")
        if task.cancelled():
            return _Outcome(None, "conservative", "deadline")
        exc = task.exception()
        if exc is not None:
            log.error("revision model work failed", exc_info=exc)
            return _Outcome(None, "conservative", "model_error")
        return task.result()

    def _reap(self, task: asyncio.Future[_Outcome]) -> None:
        self._abandoned.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.debug("abandoned revision work ended with %r", task.exception())

    def _requery(self, plan: _Plan, prompt: str) -> Requery:
        step = plan.request.step
        history = tuple(o for o in plan.request.observations if o.seq != step.seq)
        spec = answer_spec(step, plan.safe, self.settings.answer_format)
        return Requery(step, history, prompt, spec)

    async def _reprompt(self, plan: _Plan, progress: _Progress, deadline: float) -> _Outcome:
        loop = asyncio.get_running_loop()
        request = plan.request
        t0 = loop.time()
        generated = await self.prompts.generate(
            request.violated,
            plan.safe,
            unparseable=plan.unparseable,
            timeout_s=(deadline - t0) / 2.0,  # the re-query keeps at least half the time left
        )
        progress.prompt_ms = (loop.time() - t0) * 1000.0
        progress.prompt, progress.prompt_source = generated.text, generated.source
        if self.model is None:
            return _Outcome(None, plan.fallback_strategy, "no_model")
        requery = self._requery(plan, progress.prompt)
        rejected: list[Rejected] = []
        reason: FallbackReason = "still_violating"
        allowed_words = action_space.describe(plan.safe)
        for _ in range(self.settings.max_requeries):
            if loop.time() >= deadline:
                return _Outcome(None, plan.fallback_strategy, "deadline")
            progress.attempts += 1
            t1 = loop.time()
            try:
                answer = await self.model.ask(
                    dataclasses.replace(requery, rejected=tuple(rejected)), deadline=deadline
                )
            except ModelError as exc:
                reason = _model_reason(exc, deadline, loop.time())
                log.info("re-query %d failed: %s", progress.attempts, exc.message)
                continue
            finally:
                progress.model_ms += (loop.time() - t1) * 1000.0
            progress.model_text, progress.mode = answer.text, answer.mode
            parsed = answer.parsed
            if isinstance(parsed, Unparseable):
                reason = "unparseable"
                rejected.append(Rejected(answer.text, f"it could not be understood ({parsed.reason})."))
                continue
            if action_space.allows(plan.safe, parsed.action):
                return _Outcome(parsed.action, "reprompt")
            reason = "still_violating"
            rejected.append(
                Rejected(answer.text, f"'{parsed.action.describe()}' is not allowed; only {allowed_words}.")
            )
        return _Outcome(None, plan.fallback_strategy, reason)

    async def _score(self, plan: _Plan, progress: _Progress, deadline: float) -> _Outcome:
        assert self.model is not None
        loop = asyncio.get_running_loop()
        progress.attempts = 1
        t0 = loop.time()
        try:
            scores = await self.model.score(self._requery(plan, plan.template), deadline=deadline)
        except ModelError as exc:
            log.info("scoring request failed: %s", exc.message)
            return _Outcome(None, plan.fallback_strategy, _model_reason(exc, deadline, loop.time()))
        finally:
            progress.model_ms = (loop.time() - t0) * 1000.0
        best = _best_scored(scores, plan.safe, plan.request.base)
        if best is None:
            return _Outcome(None, plan.fallback_strategy, "no_scores")
        return _Outcome(best, "constrained")


def _model_reason(exc: ModelError, deadline: float, now: float) -> FallbackReason:
    if exc.kind == "timeout":
        return "deadline" if now >= deadline - 1e-3 else "model_timeout"
    return "model_error"


def _best_scored(scores: Mapping[int, float] | None, safe: int, base: Action | None) -> Action | None:
    """The highest-scoring allowed action; ties go to the more conservative speed, then the base lateral."""
    if not scores or not safe:
        return None
    candidates = [
        i
        for i, s in scores.items()
        if 0 <= i < ACTION_COUNT and safe >> i & 1 and not math.isnan(s) and s != -math.inf
    ]
    if not candidates:
        return None

    def key(i: int) -> tuple[float, int, bool]:
        action = Action.from_index(i)
        lon = -list(Longitudinal).index(action.longitudinal)  # stop first
        return (scores[i], lon, base is not None and action.lateral == base.lateral)

    return Action.from_index(max(candidates, key=key))


def _since(started: float) -> float:
    return round((asyncio.get_running_loop().time() - started) * 1000.0, 3)
