"""Python client of the GuardAD gateway: sync and async, over REST or gRPC, with retries and timeouts.

    from guardad_client import GuardClient
    with GuardClient("http://127.0.0.1:8080", api_key="...") as guard:
        decision = guard.check({"session_id": "car-1", "seq": 1, "timestamp": 0.0, "action": {"text": "stop"}})

Its own distribution (``pip install ./clients/python``: httpx, grpcio and protobuf, nothing of the servers).

Errors are the server's taxonomy, one table (:mod:`guardad_client.errors`, which the servers use too), all
subclasses of :class:`GuardError`:

- :class:`InvalidInput` (its subclass :class:`RuleError`): malformed, or breaks an API rule; ``fields``
- :class:`Unauthenticated`, :class:`Forbidden`: a missing or unknown API key
- :class:`NotFound`, :class:`Conflict`: nothing to resubmit; a stale or reused seq
- :class:`TooLarge`: body, frame, entities or batch over the server's limit (never retried)
- :class:`RateLimited`: the tenant is over its rate; ``retry_after_s`` (retried)
- :class:`NotReady`: the server, or a part it needs, cannot answer now; also an unreachable server (retried)
- :class:`DeadlineExceeded`; :class:`GuardError` itself is a server bug

They are read from the gRPC status details (``ErrorInfo`` reason, ``BadRequest``, ``RetryInfo``) or the REST
body's ``error``, the code or status only when there are none. Retries (exponential backoff, at least the
server's RetryInfo / Retry-After) cover the table's retryable errors only; re-sending a step is safe because an
identical retry of a seq returns the same decision.
"""

from guardad_client._client import AsyncGuardClient, GuardClient, Transport
from guardad_client._types import BatchItem, CheckResponse, ConstraintState, DecidedAction, ViolatedConstraint
from guardad_client.errors import (
    Conflict,
    DeadlineExceeded,
    FieldViolation,
    Forbidden,
    GuardError,
    InvalidInput,
    NotFound,
    NotReady,
    RateLimited,
    RuleError,
    TooLarge,
    Unauthenticated,
)

__all__ = [
    "AsyncGuardClient",
    "BatchItem",
    "CheckResponse",
    "Conflict",
    "ConstraintState",
    "DeadlineExceeded",
    "DecidedAction",
    "FieldViolation",
    "Forbidden",
    "GuardClient",
    "GuardError",
    "InvalidInput",
    "NotFound",
    "NotReady",
    "RateLimited",
    "RuleError",
    "TooLarge",
    "Transport",
    "Unauthenticated",
    "ViolatedConstraint",
]
