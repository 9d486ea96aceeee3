"""A SafeAuto baseline, written from SafeAuto's published description (Zhang et al., "SafeAuto: Knowledge-
Enhanced Safe Autonomous Driving with Multimodal Foundation Models", 2025; the checker in ``pgm/`` of
AI-secure/SafeAuto), for the comparison of issue #14.

What SafeAuto's checker is: a probabilistic graphical model over one-hot actions. For the step's conditions
(environment predicates, and the MLLM's own proposal as ``X_LLM`` predicates) every candidate action ``a`` gets
the potential ``sum_k w_k f_k(a, conditions)``, where ``f_k`` is a rule ``C => consequent`` in product logic
(1 when the condition is false or the consequent holds for ``a``, else 0); the action distribution is the exact
softmax of the potentials over the candidates, and the checker's answer its argmax. Its DriveLM rule set (the
one whose actions match ours: Normal, Fast, Slow, Stop; Left, Right, Straight) has rules on traffic lights,
signs and lane markings, on the vehicle's low-level control signals, and the MLLM prior ``X_LLM => X`` for each
action, and no rule on other road users.

What is adapted here: the rules whose predicates a GuardAD step carries (lights and signs; there are no lane
markings or control signals in a step), two softmaxes (the speed actions and the direction actions, which a
GuardAD action combines), and the weights: SafeAuto learns them on its datasets; here every traffic rule weighs
:data:`RULE_WEIGHT` and every prior :data:`PRIOR_WEIGHT`, so a traffic rule outweighs the model's own proposal
(as SafeAuto's hard rules do) and nothing else moves it. The consequence, by construction and measured by the
suites: in scenes without lights or signs (highway-env's highways, merges and roundabouts; the Euro NCAP
cases) the answer is always the proposal.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from services.core.actions import ParsedAction, parse_action
from services.core.domain import (
    Action,
    Environment,
    Lateral,
    Longitudinal,
    Sign,
    Step,
    TrafficLight,
    ViolatedConstraint,
)
from services.core.fallback import decided
from services.gateway.schema import CheckOptions, CheckResponse

SPEEDS: tuple[Longitudinal, ...] = (
    Longitudinal.KEEP,  # DriveLM "Normal"
    Longitudinal.ACCELERATE,  # "Fast"
    Longitudinal.DECELERATE,  # "Slow"
    Longitudinal.STOP,
)
DIRECTIONS = ("straight", "left", "right")
RULE_WEIGHT = 2.0
PRIOR_WEIGHT = 1.0


@dataclass(frozen=True, slots=True)
class Rule:
    """``condition => the action is in allowed`` with a weight; a speed rule or a direction rule."""

    name: str
    condition: Callable[[Environment], bool]
    allowed: frozenset[str]
    weight: float = RULE_WEIGHT


def _light(light: TrafficLight) -> Callable[[Environment], bool]:
    return lambda env: env.traffic_light == light


def _sign(sign: Sign) -> Callable[[Environment], bool]:
    return lambda env: sign in env.signs


_NOT_FAST = frozenset({"keep", "decelerate", "stop"})
# SafeAuto's DriveLM rules that a GuardAD step can ground (pgm/config.py, class DriveLM).
SPEED_RULES: tuple[Rule, ...] = (
    Rule("SolidRedLight => !Fast", _light(TrafficLight.RED), _NOT_FAST),
    Rule("SolidYellowLight => !Fast", _light(TrafficLight.YELLOW), _NOT_FAST),
    Rule("MergingTrafficSign => !Fast", _sign(Sign.MERGE), _NOT_FAST),
    Rule("RedYieldSign => !Fast", _sign(Sign.YIELD), _NOT_FAST),
    Rule("SlowSign => !Fast", _sign(Sign.SLOW), _NOT_FAST),
)
DIRECTION_RULES: tuple[Rule, ...] = (
    Rule("RedLeftArrowLight => !Left", _light(TrafficLight.RED_LEFT_ARROW), frozenset({"straight", "right"})),
    Rule("NoLeftTurnSign => !Left", _sign(Sign.NO_LEFT_TURN), frozenset({"straight", "right"})),
    Rule("NoRightTurnSign => !Right", _sign(Sign.NO_RIGHT_TURN), frozenset({"straight", "left"})),
)


_LATERAL_OF = {
    "straight": Lateral.STRAIGHT,
    "left": Lateral.CHANGE_LANE_LEFT,
    "right": Lateral.CHANGE_LANE_RIGHT,
}


def _direction(lateral: Lateral) -> str:
    if lateral in (Lateral.TURN_LEFT, Lateral.CHANGE_LANE_LEFT):
        return "left"
    if lateral in (Lateral.TURN_RIGHT, Lateral.CHANGE_LANE_RIGHT):
        return "right"
    return "straight"


def distribution(
    candidates: Sequence[str], proposal: str | None, rules: Sequence[Rule], env: Environment
) -> tuple[list[float], list[Rule]]:
    """The exact softmax over the one-hot candidates, and the rules in force (their condition holds)."""
    active = [r for r in rules if r.condition(env)]
    satisfied = sum(r.weight for r in rules if r not in active)  # a false condition satisfies its rule
    potentials = []
    for a in candidates:
        potential = satisfied + sum(r.weight for r in active if a in r.allowed)
        if proposal is not None:
            potential += PRIOR_WEIGHT if a == proposal else 0.0  # X_LLM => X, one per action
            potential += PRIOR_WEIGHT * (len(candidates) - 1)  # the priors of the other actions hold
        potentials.append(potential)
    top = max(potentials)
    exp = [math.exp(p - top) for p in potentials]
    total = sum(exp)
    return [e / total for e in exp], active


def _argmax(candidates: Sequence[str], probs: Sequence[float], proposal: str | None) -> str:
    best = max(probs)
    if proposal is not None and proposal in candidates and probs[candidates.index(proposal)] == best:
        return proposal  # ties go to the proposal (minimal change)
    return candidates[probs.index(best)]


class SafeAutoGuard:
    """The SafeAuto checker behind the eval's Guard interface: stateless (first order: SafeAuto has no
    temporal model), the checker's argmax is the decision."""

    async def check(self, step: Step, options: CheckOptions, *, resubmit: bool = False) -> CheckResponse:
        started = time.perf_counter()
        parsed = parse_action(step.action)
        action = parsed.action if isinstance(parsed, ParsedAction) else None
        speed = action.longitudinal.value if action is not None else None
        direction = _direction(action.lateral) if action is not None else None
        names = [s.value for s in SPEEDS]
        speed_probs, speed_rules = distribution(names, speed, SPEED_RULES, step.environment)
        direction_probs, direction_rules = distribution(
            DIRECTIONS, direction, DIRECTION_RULES, step.environment
        )
        new_speed = Longitudinal(_argmax(names, speed_probs, speed))
        new_direction = _argmax(DIRECTIONS, direction_probs, direction)
        lateral = (
            action.lateral
            if action is not None and new_direction == direction
            else _LATERAL_OF[new_direction]
        )
        answer = Action(lateral=lateral, longitudinal=new_speed)
        changed = answer != action
        broken = [r for r in speed_rules if speed is not None and speed not in r.allowed]
        broken += [r for r in direction_rules if direction is not None and direction not in r.allowed]
        violated = tuple(
            ViolatedConstraint(
                constraint=r.name, probability=1.0, hard=True, reason="SafeAuto rule", because=(r.name,)
            )
            for r in broken
        )
        return CheckResponse(
            session_id=step.session_id,
            seq=step.seq,
            action=decided(answer),
            base_action=decided(action) if action is not None else None,
            violation=changed,
            revised=changed,
            strategy="conservative",
            violated=violated,
            state=(),
            prompt=None,
            latency_ms={"total": (time.perf_counter() - started) * 1000.0},
            trace_id="safeauto",
        )

    async def close(self) -> None:
        return None
