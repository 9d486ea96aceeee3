"""The 5 x 4 action grid as bitmasks: membership, the most conservative choice, and plain-words descriptions."""

from __future__ import annotations

import functools
from typing import Literal

from services.core.domain import ACTION_COUNT, ALL_ACTIONS_MASK, LATERALS, LONGITUDINALS, Action, Lateral

_LON = len(LONGITUDINALS)

LATERAL_WORDS = {
    "straight": "go straight",
    "turn_left": "turn left",
    "turn_right": "turn right",
    "change_lane_left": "change lane to the left",
    "change_lane_right": "change lane to the right",
}
LONGITUDINAL_WORDS = {
    "stop": "stop",
    "decelerate": "decelerate",
    "keep": "keep speed",
    "accelerate": "accelerate",
}


def allows(mask: int, action: Action) -> bool:
    return bool(mask >> action.index & 1)


def mask_of(*actions: Action) -> int:
    out = 0
    for a in actions:
        out |= 1 << a.index
    return out


def actions_in(mask: int) -> list[Action]:
    return [Action.from_index(i) for i in range(ACTION_COUNT) if mask >> i & 1]


def most_conservative(mask: int, base: Action | None) -> Action:
    """The most conservative allowed action: keep the base lateral if allowed (else straight, else the first
    allowed lateral), then the most conservative longitudinal (stop < decelerate < keep < accelerate)."""
    if mask & ALL_ACTIONS_MASK == 0:
        raise ValueError("no action is allowed")
    preferred = [base.lateral] if base is not None else []
    preferred += [Lateral.STRAIGHT, *LATERALS]
    for lateral in preferred:
        row = LATERALS.index(lateral) * _LON
        for j in range(_LON):  # LONGITUDINALS are ordered from most to least conservative
            if mask >> (row + j) & 1:
                return Action.from_index(row + j)
    raise AssertionError("unreachable: mask is non-empty")


@functools.lru_cache(maxsize=8192)  # a pure function of its arguments, on every violation's fallback
def closest_allowed(mask: int, base: Action | None) -> Action:
    """Minimal intervention: the allowed action closest to the proposal. The lateral part is kept when any
    action with it is allowed (else straight, else the most conservative choice), and the longitudinal part is
    the allowed one nearest the proposed one on stop < decelerate < keep < accelerate (ties go to the more
    conservative). Without a proposal (it was unparseable) this is the most conservative action."""
    if base is None:
        return most_conservative(mask, None)
    if mask & ALL_ACTIONS_MASK == 0:
        raise ValueError("no action is allowed")
    want = LONGITUDINALS.index(base.longitudinal)
    for lateral in (base.lateral, Lateral.STRAIGHT):
        row = LATERALS.index(lateral) * _LON
        allowed = [j for j in range(_LON) if mask >> (row + j) & 1]
        if allowed:
            j = min(allowed, key=lambda k: (abs(k - want), k))
            return Action.from_index(row + j)
    return most_conservative(mask, base)


def safe_mask(hard_allowed: int, soft_allowed: int) -> int:
    """The actions a final answer may take: those every active hard constraint allows and, where that leaves
    any, every active soft one too (hard & soft when non-empty, else hard)."""
    both = hard_allowed & soft_allowed
    return both if both else hard_allowed


FallbackPolicy = Literal["closest", "most_conservative"]


def fallback_action(mask: int, base: Action | None, policy: FallbackPolicy = "closest") -> Action:
    """The guaranteed-safe fallback's action under ``policy``: the closest allowed action (the default) or the
    most conservative one."""
    if policy == "closest":
        return closest_allowed(mask, base)
    return most_conservative(mask, base)


@functools.lru_cache(maxsize=4096)  # a pure function of the mask, on every violation's prompt
def describe(mask: int) -> str:
    """Plain words for an allowed set, e.g. 'stop or decelerate', for prompts and reasons."""
    acts = actions_in(mask)
    lats = {a.lateral for a in acts}
    lons = {a.longitudinal for a in acts}
    product = len(acts) == len(lats) * len(lons)
    lon_words = " or ".join(LONGITUDINAL_WORDS[o.value] for o in LONGITUDINALS if o in lons)
    if product and len(lats) == len(LATERALS):
        return lon_words
    excluded = [lat for lat in LATERALS if lat not in lats]
    if product and len(excluded) <= 2:
        lat_words = "do not " + " or ".join(LATERAL_WORDS[x.value] for x in excluded)
    else:
        lat_words = " or ".join(LATERAL_WORDS[x.value] for x in LATERALS if x in lats)
    if product and len(lons) == len(LONGITUDINALS):
        return lat_words
    if product:
        return f"{lat_words}, and {lon_words}"
    return "; ".join(a.describe() for a in acts)
