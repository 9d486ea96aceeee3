"""Calling another GuardAD service over gRPC (the gateway's remote parts): one retry where the error table
allows it, its readiness from the health service (:func:`serving`), and the remote status as the shared taxonomy (decoded from the status details by
:func:`services.core.error_details.error_from_rpc`, the decoder every client shares)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import TypeVar

import grpc.aio
from grpc_health.v1 import health_pb2, health_pb2_grpc

from services.core import errors
from services.core.error_details import error_from_rpc

T = TypeVar("T")


def remote_error(exc: grpc.aio.AioRpcError, service: str) -> errors.GuardError:
    """A remote service's status as the shared taxonomy, read from its details (the one table of
    :mod:`services.core.errors`); a service that cannot be reached or answer in time is NotReady here."""
    error = error_from_rpc(exc)
    if isinstance(error, errors.NotReady | errors.DeadlineExceeded):
        return errors.NotReady(f"the {service} service is unavailable ({exc.code().name}): {error.message}")
    return error


async def call_with_retry(call: Callable[[float], Awaitable[T]], timeout_s: float, service: str) -> T:
    """One call, retried once when the table calls its error retryable (unavailable, rate limited: never a
    too-large or invalid request), after the server's RetryInfo if it sent one, while at least half of the
    time budget is left after that wait (the calls are idempotent: an identical retry of a step returns the
    stored decision). Never longer than ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    try:
        return await call(timeout_s)
    except grpc.aio.AioRpcError as exc:
        error = error_from_rpc(exc)
        wait = error.retry_after_s if isinstance(error, errors.RateLimited) else None
        left = deadline - time.monotonic() - (wait or 0.0)
        if not error.retryable or left < timeout_s / 2:
            raise remote_error(exc, service) from None
    if wait:
        await asyncio.sleep(wait)
    try:
        return await call(deadline - time.monotonic())
    except grpc.aio.AioRpcError as exc:
        raise remote_error(exc, service) from None


async def serving(channel: grpc.aio.Channel, service: str, timeout_s: float) -> bool:
    """Whether the standard gRPC health service behind ``channel`` says ``service`` is SERVING: a remote
    part's ``ready()``. A service that cannot be asked in ``timeout_s`` is not."""
    try:
        response = await health_pb2_grpc.HealthStub(channel).Check(  # type: ignore[attr-defined]
            health_pb2.HealthCheckRequest(service=service), timeout=timeout_s
        )
    except grpc.aio.AioRpcError:
        return False
    return bool(response.status == health_pb2.HealthCheckResponse.SERVING)
