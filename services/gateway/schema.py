"""The public API's request and response bodies, beyond the shared domain types."""

from __future__ import annotations

import base64
import binascii
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator
from pydantic_core import to_json

from services.core.domain import Decision, Step
from services.core.errors import InvalidInput, TooLarge


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Frame(_Model):
    """A front-camera frame, base64-encoded: exactly one of the two fields."""

    jpeg_b64: str | None = None
    png_b64: str | None = None

    @model_validator(mode="after")
    def _one(self) -> Frame:
        if (self.jpeg_b64 is None) == (self.png_b64 is None):
            raise ValueError("a frame is either {'jpeg_b64': ...} or {'png_b64': ...}")
        return self

    def decode(self, max_b64_bytes: int) -> bytes:
        """The encoded image bytes; the base64 length is checked before decoding."""
        encoded = self.jpeg_b64 if self.jpeg_b64 is not None else self.png_b64
        assert encoded is not None
        if len(encoded) > max_b64_bytes:
            raise TooLarge(f"frame of {len(encoded)} base64 bytes; the limit is {max_b64_bytes}")
        try:
            return base64.b64decode(encoded, validate=True)
        except (binascii.Error, ValueError) as exc:
            raise InvalidInput(f"frame: not valid base64 ({exc})") from exc


class CheckOptions(_Model):
    """Per-request overrides of the server's defaults."""

    n: Annotated[int, Field(ge=1, le=64)] | None = None
    k: Annotated[int, Field(ge=1, le=64)] | None = None
    strategy: Literal["reprompt", "conservative", "constrained"] | None = None
    deadline_ms: Annotated[float, Field(gt=0, le=60_000)] | None = None
    model: Annotated[str, Field(max_length=256)] | None = None
    resubmit: bool = Field(
        default=False,
        description="This step carries the caller's own revised action for a seq already answered with a prompt.",
    )


@dataclass(frozen=True, slots=True)
class CheckInput:
    """One step to decide, as every transport hands it to the core: the step, the encoded frame, options."""

    step: Step
    frame: bytes | None = None
    options: CheckOptions = CheckOptions()


class CheckRequest(Step):
    """A step, optionally with a frame (perception runs when the step carries no entities) and options."""

    frame: Frame | None = None
    options: CheckOptions = CheckOptions()

    def as_step(self) -> Step:
        # The fields were validated as this model's (a Step subclass): copy them over, don't validate again.
        return Step.model_construct(
            self.model_fields_set & _STEP_FIELDS, **{name: getattr(self, name) for name in _STEP_FIELDS}
        )

    def as_input(self, max_frame_b64_bytes: int) -> CheckInput:
        frame = self.frame.decode(max_frame_b64_bytes) if self.frame is not None else None
        return CheckInput(self.as_step(), frame, self.options)


_STEP_FIELDS = frozenset(Step.model_fields)


class CheckResponse(Decision):
    """The decision, plus a trace id for logs and audit records."""

    trace_id: str

    # The decision's JSON, encoded once: the REST response's body and the inspector's record share it.
    _decision_json: bytes | None = PrivateAttr(default=None)

    def decision_json(self) -> bytes:
        """The decision as JSON, as a :class:`Decision` field serialises it (no trace id), encoded once."""
        if self._decision_json is None:
            self._decision_json = _DECISION_SERIALIZER.to_json(self, by_alias=True)
        return self._decision_json

    def encoded_decision(self) -> bytes | None:
        """:meth:`decision_json` if it was encoded already (by the REST response), else None."""
        return self._decision_json

    def response_json(self) -> bytes:
        """This response as JSON, byte for byte what ``model_dump_json(by_alias=True)`` writes (the trace id
        is the last field), built from :meth:`decision_json`."""
        return b"".join((self.decision_json()[:-1], b',"trace_id":', to_json(self.trace_id), b"}"))

    def model_copy(self, *, update: Mapping[str, Any] | None = None, deep: bool = False) -> Self:
        copied = super().model_copy(update=update, deep=deep)
        copied._decision_json = None  # a copy may differ: it encodes itself
        return copied


_DECISION_SERIALIZER = Decision.__pydantic_serializer__


class BatchRequest(_Model):
    steps: list[CheckRequest]


class BatchItem(_Model):
    """One step's outcome in a batch: a decision, or the error that step got."""

    decision: CheckResponse | None = None
    error: str | None = None
    status: int = 200
    detail: str | None = None


class BatchResponse(_Model):
    results: list[BatchItem]
