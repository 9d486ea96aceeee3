"""The perception service's REST transport: the HTTP twin of the ``guardad.v1.Perception`` gRPC service.

A frame arrives as ``multipart/form-data`` (a file field named ``frame``; several for a batch) or as JSON with
the bytes in base64 (``{"jpeg_b64": ...}`` or ``{"png_b64": ...}``; a batch is ``{"frames": [...]}``). The
frame's format is read from its bytes; the JSON key only has to agree with them. Limits: the request body is
capped by ``ServerSettings.max_body_bytes`` (413 before it is read); frame bytes, pixels and batch size by the
core's settings (413). A corrupt or unsupported frame, bad base64 or a malformed body is 400 with the reason.
"""

from __future__ import annotations

import base64
from typing import Annotated, Any, TypeVar

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    ValidationError,
    WithJsonSchema,
    model_validator,
)
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException

from services.core.errors import InvalidInput
from services.core.rest import BodySizeLimit, add_docs_routes, add_health_routes, install_error_handlers
from services.core.service_auth import require_service_token
from services.core.settings import ServerSettings
from services.core.tracing import TraceContext

from .core import PerceptionCore, PerceptionResult

FRAME_FIELD = "frame"
_MAGIC = {"jpeg_b64": (b"\xff\xd8", "JPEG"), "png_b64": (b"\x89PNG\r\n\x1a\n", "PNG")}


def _from_base64(value: object) -> bytes:
    if not isinstance(value, str):
        raise ValueError("expected a base64 string")
    try:
        # Line breaks (as `base64` writes them) are tolerated; other characters outside the alphabet are not.
        return base64.b64decode("".join(value.split()), validate=True)
    except ValueError as exc:  # binascii.Error, or non-ASCII characters
        raise ValueError(f"not valid base64: {exc}") from None


Base64Image = Annotated[
    bytes,
    PlainValidator(_from_base64),
    WithJsonSchema({"type": "string", "contentEncoding": "base64"}),
]


class Base64Frame(BaseModel):
    """One frame in JSON: exactly one of ``jpeg_b64`` or ``png_b64`` (standard base64 alphabet)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    jpeg_b64: Base64Image | None = Field(default=None, description="A JPEG frame, base64-encoded.")
    png_b64: Base64Image | None = Field(default=None, description="A PNG frame, base64-encoded.")

    @model_validator(mode="after")
    def _one_frame(self) -> Base64Frame:
        given = [key for key in _MAGIC if getattr(self, key) is not None]
        if len(given) != 1:
            raise ValueError("give the frame as exactly one of jpeg_b64 or png_b64")
        key = given[0]
        data: bytes = getattr(self, key)
        for other, (magic, fmt) in _MAGIC.items():
            if other != key and data.startswith(magic):
                raise ValueError(f"{key} holds a {fmt} image: send it as {other}")
        return self

    @property
    def data(self) -> bytes:
        return self.jpeg_b64 if self.jpeg_b64 is not None else self.png_b64 or b""


class Base64Batch(BaseModel):
    """Several frames in JSON, perceived in one call; results come in the same order."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    frames: list[Base64Frame]


class BatchResponse(BaseModel):
    results: list[PerceptionResult] = Field(description="One result per frame, in request order.")


M = TypeVar("M", bound=BaseModel)


def _request_body(json_schema: dict[str, Any], *, batch: bool) -> dict[str, Any]:
    """The OpenAPI request body of an endpoint taking multipart or JSON (parsed by hand, so not inferred)."""
    frame: dict[str, Any] = {"type": "string", "format": "binary", "description": "A JPEG or PNG frame."}
    field = {"type": "array", "items": frame} if batch else frame
    multipart = {"type": "object", "required": [FRAME_FIELD], "properties": {FRAME_FIELD: field}}
    return {
        "requestBody": {
            "required": True,
            "content": {
                "multipart/form-data": {"schema": multipart},
                "application/json": {"schema": json_schema},
            },
        }
    }


_FRAME_SCHEMA: dict[str, Any] = Base64Frame.model_json_schema()
_BATCH_SCHEMA: dict[str, Any] = {
    "type": "object",
    "required": ["frames"],
    "properties": {"frames": {"type": "array", "items": _FRAME_SCHEMA}},
    "additionalProperties": False,
}


def _validated(model: type[M], body: bytes) -> M:
    try:
        return model.model_validate_json(body)
    except ValidationError as exc:
        raise RequestValidationError(exc.errors(include_url=False, include_input=False)) from None


async def _form_frames(request: Request) -> list[bytes]:
    try:
        form = await request.form()
    except HTTPException as exc:  # starlette's answer to a malformed multipart body
        raise InvalidInput(f"malformed multipart body: {exc.detail}") from None
    try:
        frames = []
        for name, value in form.multi_items():
            if name != FRAME_FIELD:
                raise InvalidInput(
                    f"unexpected form field {name!r}: send each frame as a {FRAME_FIELD!r} file"
                )
            if not isinstance(value, UploadFile):
                raise InvalidInput(
                    f"the {FRAME_FIELD!r} field must be a file part (e.g. curl -F {FRAME_FIELD}=@photo.jpg)"
                )
            frames.append(await value.read())
        return frames
    finally:
        await form.close()


async def _frames(request: Request, *, batch: bool) -> list[bytes]:
    """The encoded frames of a request, whichever way they came (see the module docstring)."""
    media = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if media == "multipart/form-data":
        return await _form_frames(request)
    if media == "application/json":
        body = await request.body()
        if batch:
            return [frame.data for frame in _validated(Base64Batch, body).frames]
        return [_validated(Base64Frame, body).data]
    raise InvalidInput(
        f"unsupported content type {media or '(none)'!r}: send multipart/form-data with a {FRAME_FIELD!r} "
        "file, or JSON with jpeg_b64 or png_b64"
    )


def create_app(settings: ServerSettings, core: PerceptionCore) -> FastAPI:
    app = FastAPI(
        title="GuardAD perception",
        version="0.1.0",
        description="Camera frames to entities and environment.",
        docs_url=None,  # add_docs_routes: Swagger UI served from this process
        redoc_url=None,
    )
    install_error_handlers(app)
    add_docs_routes(app)

    async def ready() -> bool:
        return core.ready

    add_health_routes(app, ready, "the detector model is not loaded")

    @app.post("/v1/perception/detect", openapi_extra=_request_body(_FRAME_SCHEMA, batch=False))
    async def detect(request: Request) -> PerceptionResult:
        """Perceive one frame: entities (nearest first), environment, traffic lights, frame size, timings."""
        frames = await _frames(request, batch=False)
        if len(frames) != 1:
            raise InvalidInput(
                f"expected one {FRAME_FIELD!r} file, got {len(frames)} "
                "(several go to /v1/perception/detect:batch)"
            )
        return await core.detect(frames[0])

    @app.post("/v1/perception/detect:batch", openapi_extra=_request_body(_BATCH_SCHEMA, batch=True))
    async def detect_batch(request: Request) -> BatchResponse:
        """Perceive several frames; a frame that fails fails the call, with its index in the message."""
        return BatchResponse(results=await core.detect_batch(await _frames(request, batch=True)))

    app.add_middleware(BodySizeLimit, limit=settings.max_body_bytes)
    require_service_token(app, settings)
    app.add_middleware(TraceContext)  # outermost: the request's span covers the rest
    return app
