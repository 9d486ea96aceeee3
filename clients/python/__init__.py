"""Python client of the GuardAD gateway: sync and async, over REST or gRPC, with retries and timeouts.

    from clients.python import GuardClient
    with GuardClient("http://127.0.0.1:8080", api_key="...") as guard:
        decision = guard.check({"session_id": "car-1", "seq": 1, "timestamp": 0.0, "action": {"text": "stop"}})

Errors are the server's taxonomy (:mod:`services.core.errors`): InvalidInput, Conflict, TooLarge, RateLimited,
Unauthenticated, Forbidden, NotReady, ... read from the gRPC status details (ErrorInfo reason) or the REST
body's ``error``, the code or status only when there are none. Retries (exponential backoff, at least the
server's RetryInfo / Retry-After) cover the table's retryable errors only: connection failures, NotReady (503 /
UNAVAILABLE) and RateLimited (429 / RESOURCE_EXHAUSTED); a too-large request is never re-sent. Re-sending a
step is safe because an identical retry of a seq returns the same decision.
"""

from clients.python._client import AsyncGuardClient, GuardClient

__all__ = ["AsyncGuardClient", "GuardClient"]
