"""What the gateway answers, as plain frozen dataclasses (the client has no pydantic): a decision with its trace
id, and a batch's items. The fields and their names are the REST API's JSON (``docs`` of the gateway;
``services/gateway/schema.py`` on the server), which ``to_dict`` gives back; a test keeps the two in step.

Reading is lenient where the server may grow: keys this client does not know are ignored, so an older client
reads a newer server's answers.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class DecidedAction:
    """An action of the 5 x 4 grid (``lateral``, ``longitudinal``) with its sentence."""

    lateral: str
    longitudinal: str
    text: str

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DecidedAction:
        return cls(str(data["lateral"]), str(data["longitudinal"]), str(data.get("text", "")))


@dataclass(frozen=True, slots=True)
class ViolatedConstraint:
    """A constraint the proposed action broke, with the ground atoms that put it in force (``because``)."""

    constraint: str
    probability: float
    hard: bool
    reason: str
    because: tuple[str, ...] = ()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ViolatedConstraint:
        return cls(
            str(data["constraint"]),
            float(data["probability"]),
            bool(data["hard"]),
            str(data.get("reason", "")),
            tuple(str(b) for b in data.get("because", ())),
        )


@dataclass(frozen=True, slots=True)
class ConstraintState:
    """One constraint of Ẑ_t: its marginal and whether it is active."""

    constraint: str
    probability: float
    active: bool

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ConstraintState:
        return cls(str(data["constraint"]), float(data["probability"]), bool(data["active"]))


@dataclass(frozen=True, slots=True)
class CheckResponse:
    """The decision on one step (the README's "Steps and decisions" says what each field means)."""

    session_id: str
    seq: int
    action: DecidedAction
    base_action: DecidedAction | None
    base_action_error: str | None
    violation: bool
    revised: bool
    strategy: str
    violated: tuple[ViolatedConstraint, ...]
    state: tuple[ConstraintState, ...]
    prompt: str | None
    latency_ms: dict[str, float]
    degraded: bool
    rules_version: str
    server_version: str
    trace_id: str

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CheckResponse:
        """A REST answer's decision (the JSON object)."""
        base = data.get("base_action")
        return cls(
            session_id=str(data["session_id"]),
            seq=int(data["seq"]),
            action=DecidedAction.from_dict(data["action"]),
            base_action=DecidedAction.from_dict(base) if base is not None else None,
            base_action_error=data.get("base_action_error"),
            violation=bool(data["violation"]),
            revised=bool(data["revised"]),
            strategy=str(data["strategy"]),
            violated=tuple(ViolatedConstraint.from_dict(v) for v in data.get("violated", ())),
            state=tuple(ConstraintState.from_dict(s) for s in data.get("state", ())),
            prompt=data.get("prompt"),
            latency_ms={str(k): float(v) for k, v in data.get("latency_ms", {}).items()},
            degraded=bool(data.get("degraded", False)),
            rules_version=str(data.get("rules_version", "")),
            server_version=str(data.get("server_version", "")),
            trace_id=str(data.get("trace_id", "")),
        )

    def to_dict(self) -> dict[str, Any]:
        """The decision as the REST API's JSON object (lists for its arrays)."""
        return _json_object(asdict(self))


@dataclass(frozen=True, slots=True)
class BatchItem:
    """One step's outcome in a batch: a ``decision``, or the ``error`` (class name), HTTP-style ``status`` and
    ``detail`` that step got (the other steps of the batch are decided regardless)."""

    decision: CheckResponse | None = None
    error: str | None = None
    status: int = 200
    detail: str | None = None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BatchItem:
        decision = data.get("decision")
        return cls(
            CheckResponse.from_dict(decision) if decision is not None else None,
            data.get("error"),
            int(data.get("status", 200)),
            data.get("detail"),
        )

    def to_dict(self) -> dict[str, Any]:
        return _json_object(asdict(self))


def _json_object(data: dict[str, Any]) -> dict[str, Any]:
    return {k: _jsonable(v) for k, v in data.items()}


def _jsonable(value: Any) -> Any:
    # asdict keeps tuples as tuples; JSON has arrays.
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value
