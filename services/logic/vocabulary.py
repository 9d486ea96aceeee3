"""The predicate vocabulary: names rule files may use, and what each means.

Four kinds of predicates (the method's taxonomy):

- *action* predicates (``Decelerate``, ``Turn_Left`` ...) describe the ego action; they appear in constraint
  declarations, which name the actions a constraint allows.
- *environment* predicates (``Solid_Red_Light``, ``Stop_Sign``, ``Ego_Stopped`` ...) hold for the whole step.
- *target-existence* and *target-motion* predicates are named ``<Region>[_Region]_<Class>_<Cue>``, e.g.
  ``Front_Left_Region_Vehicle_Exists`` or ``Front_Center_Bicycle_Approaching``. They are grounded on one entity;
  all target predicates of one rule body refer to the same entity. The region part may be left out (any region).

Target predicates are stored per entity as a compact *signature* (region index, class index, cue bits), so the
truth of every target predicate of a rule set can be looked up from it.
"""

from __future__ import annotations

from dataclasses import dataclass

from services.core.domain import (
    ACTION_COUNT,
    LATERALS,
    LONGITUDINALS,
    EntityClass,
    Lateral,
    Longitudinal,
    Region,
    Sign,
    TrafficLight,
)

REGIONS: tuple[Region, ...] = tuple(Region)
CLASSES: tuple[EntityClass, ...] = tuple(EntityClass)


def _mask(indices: object) -> int:
    out = 0
    for i in indices:  # type: ignore[attr-defined]
        out |= 1 << i
    return out


def _region_mask(*regions: Region) -> int:
    return _mask(REGIONS.index(r) for r in regions)


def _class_mask(*classes: EntityClass) -> int:
    return _mask(CLASSES.index(c) for c in classes)


ALL_REGIONS = _region_mask(*REGIONS)
ALL_CLASSES = _class_mask(*CLASSES)

REGION_TOKENS: dict[str, int] = {
    "front_left": _region_mask(Region.FRONT_LEFT),
    "front_center": _region_mask(Region.FRONT_CENTER),
    "front_right": _region_mask(Region.FRONT_RIGHT),
    "front": _region_mask(Region.FRONT_LEFT, Region.FRONT_CENTER, Region.FRONT_RIGHT),
    "left": _region_mask(Region.LEFT),
    "right": _region_mask(Region.RIGHT),
    "rear": _region_mask(Region.REAR),
    "any": ALL_REGIONS,
}

_VEHICLES = (EntityClass.CAR, EntityClass.BUS, EntityClass.TRUCK, EntityClass.MOTORCYCLE, EntityClass.VEHICLE)
CLASS_TOKENS: dict[str, int] = {
    "vehicle": _class_mask(*_VEHICLES),
    "car": _class_mask(EntityClass.CAR),
    "bus": _class_mask(EntityClass.BUS),
    "truck": _class_mask(EntityClass.TRUCK),
    "motorcycle": _class_mask(EntityClass.MOTORCYCLE),
    "pedestrian": _class_mask(EntityClass.PEDESTRIAN),
    "bicycle": _class_mask(EntityClass.CYCLIST),
    "cyclist": _class_mask(EntityClass.CYCLIST),
    "vru": _class_mask(EntityClass.PEDESTRIAN, EntityClass.CYCLIST),
    "object": ALL_CLASSES,
}

# Motion and geometry cues of one entity at one step, as bits.
CUES: tuple[str, ...] = (
    "exists",
    "approaching",
    "away",
    "crossing",
    "crossing_left_to_right",
    "crossing_right_to_left",
    "cutting_in",
    "static",
    "closing_fast",
    "near",
    "adjacent",
    # Path cues (appended: stored windows keep their bit positions). The path is the step's ``ego.path`` (the
    # intended route as a polyline), else straight ahead; see services/logic/features.py.
    "in_path",
    "near_path",
    "conflict",
    "soon",
    # Physics cues (services/logic/rss.py): RSS safe distances, and each longitudinal action judged over the
    # decision's horizon (the state it leads to before the next step), lane changes likewise.
    "rss_unsafe",
    "unsafe_accelerate",
    "unsafe_keep",
    "unsafe_decelerate",
    "unsafe_stop",
    "unsafe_lane_change_left",
    "unsafe_lane_change_right",
    "short_headway",
    # No velocity is known for the entity (none given, none derivable yet): the physics cannot judge it.
    "unknown_motion",
    # On its motion relative to the ego it will be out of the ego's way by the next step (passed behind the ego,
    # or moved off sideways beyond the lateral margin): a track that then drops out of view has left, not been
    # missed. Set only on entities with a physics verdict.
    "clearing",
    # A lane change to that side, keeping speed, takes the ego clear of this entity sideways before it could
    # be reached however hard it brakes, and a lane is known there (traffic is seen in it): the lateral way out
    # of a gap that keeping straight on would make unsafe (services/logic/rss.py lane_change_escape).
    "escape_left",
    "escape_right",
)
CUE_BIT: dict[str, int] = {name: 1 << i for i, name in enumerate(CUES)}


@dataclass(frozen=True, slots=True)
class TargetPredicate:
    """A target predicate: holds for an entity whose region, class and cues match."""

    name: str
    region_mask: int
    class_mask: int
    cue_bit: int

    def holds(self, region_index: int, class_index: int, cues: int) -> bool:
        return bool(
            (self.region_mask >> region_index) & 1
            and (self.class_mask >> class_index) & 1
            and cues & self.cue_bit
        )


def _build_target_names() -> dict[str, TargetPredicate]:
    names: dict[str, TargetPredicate] = {}
    region_variants: list[tuple[str, int]] = [("", ALL_REGIONS)]
    for token, mask in REGION_TOKENS.items():
        region_variants.append((token + "_", mask))
        region_variants.append((token + "_region_", mask))
    for prefix, rmask in region_variants:
        for ctoken, cmask in CLASS_TOKENS.items():
            for cue in CUES:
                key = f"{prefix}{ctoken}_{cue}"
                names[key] = TargetPredicate(key, rmask, cmask, CUE_BIT[cue])
    return names


_TARGETS = _build_target_names()

# Environment and ego predicates, as bits of one int per step.
ENV_PREDICATES: tuple[str, ...] = (
    "solid_red_light",
    "red_light",
    "yellow_light",
    "green_light",
    "red_left_arrow",
    "no_traffic_light",
    "stop_sign",
    "yield_sign",
    "no_left_turn_sign",
    "no_right_turn_sign",
    "pedestrian_crossing_sign",
    "slow_sign",
    "merge_sign",
    "speed_limit_sign",
    "ego_stopped",
    "ego_moving",
    "ego_fast",
    "ego_in_junction",
)
ENV_BIT: dict[str, int] = {name: 1 << i for i, name in enumerate(ENV_PREDICATES)}
EGO_PREDICATE_BITS = (
    ENV_BIT["ego_stopped"] | ENV_BIT["ego_moving"] | ENV_BIT["ego_fast"] | ENV_BIT["ego_in_junction"]
)

LIGHT_BITS: dict[TrafficLight, int] = {
    TrafficLight.RED: ENV_BIT["solid_red_light"] | ENV_BIT["red_light"],
    TrafficLight.YELLOW: ENV_BIT["yellow_light"],
    TrafficLight.GREEN: ENV_BIT["green_light"],
    TrafficLight.RED_LEFT_ARROW: ENV_BIT["red_left_arrow"],
    TrafficLight.NONE: ENV_BIT["no_traffic_light"],
}
SIGN_BITS: dict[Sign, int] = {sign: ENV_BIT[f"{sign.value}_sign"] for sign in Sign}

# The entity-free target predicate: the entity was observed at that step.
SEEN = "seen"


def _lateral_mask(*laterals: Lateral) -> int:
    out = 0
    for lat in laterals:
        for j in range(len(LONGITUDINALS)):
            out |= 1 << (LATERALS.index(lat) * len(LONGITUDINALS) + j)
    return out


def _longitudinal_mask(*longitudinals: Longitudinal) -> int:
    out = 0
    for lon in longitudinals:
        for i in range(len(LATERALS)):
            out |= 1 << (i * len(LONGITUDINALS) + LONGITUDINALS.index(lon))
    return out


# Action predicates: the set (bitmask over the 5 x 4 grid) of actions for which each holds.
ACTION_PREDICATES: dict[str, int] = {
    "accelerate": _longitudinal_mask(Longitudinal.ACCELERATE),
    "keep_speed": _longitudinal_mask(Longitudinal.KEEP),
    "keep": _longitudinal_mask(Longitudinal.KEEP),
    "decelerate": _longitudinal_mask(Longitudinal.DECELERATE),
    "stop": _longitudinal_mask(Longitudinal.STOP),
    "go_straight": _lateral_mask(Lateral.STRAIGHT),
    "straight": _lateral_mask(Lateral.STRAIGHT),
    "turn_left": _lateral_mask(Lateral.TURN_LEFT),
    "turn_right": _lateral_mask(Lateral.TURN_RIGHT),
    "turn": _lateral_mask(Lateral.TURN_LEFT, Lateral.TURN_RIGHT),
    "change_lane_left": _lateral_mask(Lateral.CHANGE_LANE_LEFT),
    "change_lane_right": _lateral_mask(Lateral.CHANGE_LANE_RIGHT),
    "lane_change": _lateral_mask(Lateral.CHANGE_LANE_LEFT, Lateral.CHANGE_LANE_RIGHT),
}
assert all(0 < m < (1 << ACTION_COUNT) for m in ACTION_PREDICATES.values())


def target_predicate(name: str) -> TargetPredicate | None:
    """The target predicate called ``name`` (case-insensitive), or None."""
    return _TARGETS.get(name.lower())


def env_predicate_bit(name: str) -> int | None:
    return ENV_BIT.get(name.lower())


def action_predicate_mask(name: str) -> int | None:
    return ACTION_PREDICATES.get(name.lower())


def known_predicate(name: str) -> bool:
    low = name.lower()
    return low in _TARGETS or low in ENV_BIT or low in ACTION_PREDICATES or low == SEEN


def describe_vocabulary() -> str:
    """A short listing of the vocabulary, for error messages and docs."""
    regions = ", ".join(t.title() for t in REGION_TOKENS)
    classes = ", ".join(t.title() for t in CLASS_TOKENS)
    cues = ", ".join(c.title() for c in CUES)
    env = ", ".join(e.title() for e in ENV_PREDICATES)
    actions = ", ".join(a.title() for a in ACTION_PREDICATES)
    return (
        f"target predicates <Region>[_Region]_<Class>_<Cue> with Region in {{{regions}}} (optional), "
        f"Class in {{{classes}}}, Cue in {{{cues}}}; Seen; environment/ego predicates {{{env}}}; "
        f"action predicates {{{actions}}}"
    )
