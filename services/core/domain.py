"""Domain types shared by every service: steps, entities, actions, constraints and decisions.

These are the contract of the whole system. They are pydantic models so that the JSON form (REST, JSONL replay
files) is validated in one place; transports convert their own wire types (protobuf) to and from these.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Lateral(StrEnum):
    """Lateral part of an ego action."""

    STRAIGHT = "straight"
    TURN_LEFT = "turn_left"
    TURN_RIGHT = "turn_right"
    CHANGE_LANE_LEFT = "change_lane_left"
    CHANGE_LANE_RIGHT = "change_lane_right"


class Longitudinal(StrEnum):
    """Longitudinal part of an ego action, listed from most to least conservative."""

    STOP = "stop"
    DECELERATE = "decelerate"
    KEEP = "keep"
    ACCELERATE = "accelerate"


LATERALS: tuple[Lateral, ...] = tuple(Lateral)
LONGITUDINALS: tuple[Longitudinal, ...] = tuple(Longitudinal)


class EntityClass(StrEnum):
    """Classes of traffic participants a step may carry."""

    CAR = "car"
    BUS = "bus"
    TRUCK = "truck"
    MOTORCYCLE = "motorcycle"
    VEHICLE = "vehicle"
    PEDESTRIAN = "pedestrian"
    CYCLIST = "cyclist"


VEHICLE_CLASSES = frozenset(
    {EntityClass.CAR, EntityClass.BUS, EntityClass.TRUCK, EntityClass.MOTORCYCLE, EntityClass.VEHICLE}
)
VRU_CLASSES = frozenset({EntityClass.PEDESTRIAN, EntityClass.CYCLIST})


class Region(StrEnum):
    """Regions relative to the ego vehicle."""

    FRONT_LEFT = "front_left"
    FRONT_CENTER = "front_center"
    FRONT_RIGHT = "front_right"
    LEFT = "left"
    RIGHT = "right"
    REAR = "rear"


class TrafficLight(StrEnum):
    """State of the traffic light that governs the ego lane."""

    RED = "red"
    YELLOW = "yellow"
    GREEN = "green"
    RED_LEFT_ARROW = "red_left_arrow"
    NONE = "none"


class Sign(StrEnum):
    """Traffic signs that rules can refer to."""

    STOP = "stop"
    YIELD = "yield"
    NO_LEFT_TURN = "no_left_turn"
    NO_RIGHT_TURN = "no_right_turn"
    PEDESTRIAN_CROSSING = "pedestrian_crossing"
    SLOW = "slow"
    MERGE = "merge"
    SPEED_LIMIT = "speed_limit"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec2 = tuple[FiniteFloat, FiniteFloat]


class Entity(_Model):
    """One traffic participant as seen at one step, in the ego frame (x forward, y left, metres)."""

    id: str | None = Field(default=None, max_length=128, description="Stable id across steps, if known.")
    cls: EntityClass = Field(alias="class", description="Participant class.")
    position: Vec2 | None = Field(default=None, description="[x_forward_m, y_left_m] in the ego frame.")
    velocity: Vec2 | None = Field(
        default=None, description="[vx, vy] m/s relative to the ego, in the ego frame."
    )
    region: Region | None = Field(default=None, description="Region; derived from position when absent.")
    box: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] | None = Field(
        default=None, description="[x1, y1, x2, y2] in image pixels."
    )
    score: Annotated[float, Field(ge=0.0, le=1.0)] | None = None

    @model_validator(mode="after")
    def _located(self) -> Entity:
        if self.position is None and self.region is None and self.box is None:
            raise ValueError("an entity needs a position, a region or a box")
        return self


class Environment(_Model):
    """Static scene context: the governing traffic light and visible signs."""

    traffic_light: TrafficLight = TrafficLight.NONE
    signs: tuple[Sign, ...] = ()


class EgoState(_Model):
    """The ego vehicle's own state."""

    speed: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] | None = Field(
        default=None, description="Ego speed in m/s."
    )
    path: tuple[Vec2, ...] | None = Field(
        default=None,
        min_length=2,
        max_length=128,
        description=(
            "The ego's intended path ahead (its route through the next metres, e.g. a turn through a junction) "
            "as a polyline in the ego frame [x_forward_m, y_left_m], nearest point first. Regions and the path "
            "cues follow it; absent: straight ahead."
        ),
    )
    in_junction: bool | None = Field(
        default=None, description="The ego is inside a junction (past its stop line); Ego_In_Junction."
    )
    horizon_s: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] | None = Field(
        default=None,
        description=(
            "How long (s) this decision holds, i.e. until the next step. Absent: the interval between this "
            "step's and the previous step's timestamps (the logic's default_horizon_s on a session's first step)."
        ),
    )
    yaw_rate: Annotated[float, Field(ge=-3.0, le=3.0, allow_inf_nan=False)] | None = Field(
        default=None,
        description=(
            "The ego's yaw rate in rad/s, positive turning left (counter-clockwise seen from above), as the "
            "vehicle's IMU or odometry reports it. The tracker turns the session's earlier positions into this "
            "step's ego frame with it, so that tracks and velocity estimates hold while the ego turns. Absent: "
            "the ego is taken to drive straight between steps."
        ),
    )


class Action(_Model):
    """A structured ego action: lateral x longitudinal."""

    lateral: Lateral
    longitudinal: Longitudinal

    @property
    def index(self) -> int:
        """Position of this action in the 5 x 4 action grid (lateral-major)."""
        return LATERALS.index(self.lateral) * len(LONGITUDINALS) + LONGITUDINALS.index(self.longitudinal)

    @staticmethod
    def from_index(index: int) -> Action:
        lat, lon = divmod(index, len(LONGITUDINALS))
        return Action(lateral=LATERALS[lat], longitudinal=LONGITUDINALS[lon])

    def describe(self) -> str:
        return f"{self.lateral.value.replace('_', ' ')}, {self.longitudinal.value}"


ACTION_COUNT = len(LATERALS) * len(LONGITUDINALS)

# Sequence numbers stay exact in every store and wire format (Redis scores are doubles, JSON numbers too).
MAX_SEQ = 2**53 - 1
ALL_ACTIONS_MASK = (1 << ACTION_COUNT) - 1


class ActionInput(_Model):
    """The proposed action in a step: free model text, a structured action, or both (structured wins)."""

    text: str | None = Field(default=None, max_length=8192, description="The driving model's answer text.")
    options: dict[str, str] | None = Field(
        default=None,
        description="Multiple-choice options (letter -> behaviour) when text is a letter answer.",
    )
    lateral: Lateral | None = None
    longitudinal: Longitudinal | None = None

    @model_validator(mode="after")
    def _something(self) -> ActionInput:
        structured = (self.lateral is None) == (self.longitudinal is None)
        if not structured:
            raise ValueError("give both lateral and longitudinal, or neither")
        if self.text is None and self.lateral is None:
            raise ValueError("an action needs 'text' or 'lateral' + 'longitudinal'")
        return self


class Step(_Model):
    """One decision point of one session."""

    session_id: str = Field(min_length=1, max_length=256)
    seq: Annotated[int, Field(ge=0, le=MAX_SEQ)]
    timestamp: FiniteFloat
    action: ActionInput
    entities: tuple[Entity, ...] = ()
    environment: Environment = Environment()
    ego: EgoState = EgoState()
    query: str | None = Field(default=None, max_length=16384)


class ViolatedConstraint(_Model):
    """A constraint in force that the base action breaks, and why it is in force."""

    constraint: str
    probability: float
    hard: bool
    reason: str
    because: tuple[str, ...] = Field(
        description="Ground atoms (predicates, entities, history) that fired it."
    )


class ConstraintState(_Model):
    """One entry of the refined safety state: a constraint's marginal and whether it is active."""

    constraint: str
    probability: float
    active: bool


class DecidedAction(_Model):
    lateral: Lateral
    longitudinal: Longitudinal
    text: str


Strategy = Literal["none", "conservative", "reprompt", "constrained", "caller"]


class Decision(_Model):
    """The guard's answer for one step."""

    session_id: str
    seq: int
    action: DecidedAction
    base_action: DecidedAction | None = Field(
        description="The proposed action as parsed; null if unparseable."
    )
    base_action_error: str | None = Field(
        default=None, description="Why the proposed action could not be parsed."
    )
    violation: bool
    revised: bool
    strategy: Strategy
    violated: tuple[ViolatedConstraint, ...]
    state: tuple[ConstraintState, ...]
    prompt: str | None
    latency_ms: dict[str, float]
    degraded: bool = False
    rules_version: str = Field(
        default="",
        description="The rule set that decided: the first 16 hex digits of its file's SHA-256 "
        "(`sha256sum FILE | cut -c1-16`); empty on decisions stored by an older server.",
    )
    server_version: str = Field(default="", description="The version of the GuardAD server that decided.")


class ConstraintInfo(_Model):
    """One constraint of the active rule set, as declared."""

    name: str
    hard: bool
    threshold: float = Field(description="The marginal at which it becomes active.")
    allowed: tuple[str, ...] = Field(description="The actions it allows, as 'lateral/longitudinal'.")
    reason: str
    line: int = Field(description="Its line in the rule file.")


class FormulaInfo(_Model):
    """One rule or formula of the active rule set."""

    text: str = Field(description="As written (without its comment).")
    weight: float | None = Field(description="Its weight; null for a hard rule.")
    line: int


class RuleSetInfo(_Model):
    """The rule set a server decides a tenant's steps with (its own, or the default)."""

    version: str = Field(description="What decisions report as rules_version.")
    source: str = Field(description="The rule file it was read from.")
    server_version: str
    constraints: tuple[ConstraintInfo, ...]
    formulas: tuple[FormulaInfo, ...]


class RulesReloaded(RuleSetInfo):
    """A reload's answer: the default rule set now in force (what every tenant without a rule set of its own
    decides on), and the version each tenant's own rule set has now."""

    tenants: dict[str, str] = Field(
        default_factory=dict,
        description="Each tenant with a rule set of its own (GUARDAD_LOGIC_TENANT_RULES): its rules_version.",
    )
