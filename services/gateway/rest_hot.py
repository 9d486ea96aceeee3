"""``POST /v1/guard/check`` past FastAPI's per-request machinery: the body validated once by pydantic-core,
the core called, the decision encoded once.

FastAPI's route for the same path stays: it documents the operation in the OpenAPI description and answers
every request this handler passes on (:meth:`HotCheck.__call__` returns False): a body that does not
validate, a content type that is not JSON. So a malformed request gets FastAPI's 400 body exactly as before,
and only a request that will be decided takes the short path. What the short path saves, per decision: the
router's match over every route, the Request object, the dependency solving (the Authorization header and
the body validated as parameters), the exit stacks, and the stdlib JSON parse before the validation.
"""

from __future__ import annotations

from pydantic import ValidationError
from starlette.types import Scope, Send

from services.core.errors import GuardError
from services.core.rest import error_response
from services.gateway.core import GatewayCore
from services.gateway.schema import CheckRequest, CheckResponse

PATH = "/v1/guard/check"

_JSON = b"application/json"
_HEADERS_END = [(b"content-type", _JSON)]


def parse_check(body: bytes) -> CheckRequest | None:
    """The request, validated from its JSON in one pass; None when it does not validate (FastAPI's route
    then answers it, with its error body)."""
    try:
        return CheckRequest.model_validate_json(body)
    except ValidationError:
        return None


def encode_check(response: CheckResponse) -> bytes:
    """The response body: the decision's one JSON encoding (the inspector's record reuses it) and the trace id."""
    return response.response_json()


def is_json(content_type: bytes | None) -> bool:
    """Whether the request says its body is JSON (``application/json``, parameters allowed); anything
    else FastAPI's route judges (it accepts ``+json`` types too)."""
    if content_type is None:
        return False
    return content_type.partition(b";")[0].strip().lower() == _JSON


class HotCheck:
    """The hot route's handler: decides a well-formed request, passes any other on."""

    def __init__(self, core: GatewayCore) -> None:
        self.core = core

    async def __call__(self, scope: Scope, body: bytes, send: Send) -> bool:
        """Answer the request and return True, or return False (nothing sent) to pass it on."""
        authorization: str | None = None
        content_type: bytes | None = None
        for name, value in scope["headers"]:
            # The first of a repeated header, as Starlette's ``headers.get`` (FastAPI's Header()) reads it.
            if name == b"authorization" and authorization is None:
                authorization = value.decode("latin-1")
            elif name == b"content-type" and content_type is None:
                content_type = value
        if not is_json(content_type):
            return False
        request = parse_check(body)
        if request is None:
            return False
        core = self.core
        try:
            tenant = core.authenticate(authorization)
            response = await core.check(tenant, request.as_input(core.settings.max_frame_b64_bytes))
        except GuardError as exc:
            await error_response(exc)(scope, _no_receive, send)
            return True
        payload = encode_check(response)
        await send(
            {
                "type": "http.response.start",
                "status": 200,
                # Starlette's Response would send these two, in this order.
                "headers": [(b"content-length", str(len(payload)).encode()), *_HEADERS_END],
            }
        )
        await send({"type": "http.response.body", "body": payload})
        return True


async def _no_receive() -> dict[str, object]:
    # A JSONResponse reads nothing; it listens for a disconnect only when streaming.
    return {"type": "http.disconnect"}
