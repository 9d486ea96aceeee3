"""The clients. One request-building core (:mod:`guardad_client._wire`); two transports (REST via httpx, gRPC
via grpcio); one retry policy read from the error table."""

from __future__ import annotations

import asyncio
import random
import ssl
import time
from collections.abc import AsyncIterable, AsyncIterator, Awaitable, Callable, Iterable, Iterator, Sequence
from typing import Any, Literal, TypeVar
from urllib.parse import quote

import grpc
import grpc.aio
import httpx

from guardad_client._proto.guardad.v1 import gateway_pb2, gateway_pb2_grpc
from guardad_client._types import BatchItem, CheckResponse
from guardad_client._wire import (
    FrameFormat,
    OptionsLike,
    StepLike,
    batch_item,
    grpc_request,
    response,
    rest_body,
)
from guardad_client.decode import from_failed_call, from_http, retry_delay
from guardad_client.errors import GuardError, InvalidInput, NotReady

T = TypeVar("T")
Transport = Literal["rest", "grpc"]


def _check_http(answer: httpx.Response) -> Any:
    if answer.status_code >= 400:
        try:
            body = answer.json()
        except ValueError:
            body = answer.text
        raise from_http(answer.status_code, body, answer.headers)
    return answer.json()


def _translate(exc: Exception) -> Exception:
    """A transport's failure as the table's error (others pass through)."""
    if isinstance(exc, httpx.TransportError):
        return NotReady(f"cannot reach the guard: {exc!r}")
    if isinstance(exc, grpc.RpcError):
        return from_failed_call(exc)
    return exc


def _reset_path(session_id: str) -> str:
    return f"/v1/sessions/{quote(session_id, safe='')}:reset"


class _Requests:
    """The stream's requests: each step converted as it is sent. A step that cannot be converted ends the
    requests there and is kept, to be raised after the decisions of the steps before it (the order a server
    error would have)."""

    def __init__(self, options: OptionsLike) -> None:
        self.options = options
        self.failed: InvalidInput | None = None

    def convert(self, step: StepLike) -> gateway_pb2.CheckRequest | None:
        try:
            return grpc_request(step, options=self.options)
        except InvalidInput as exc:
            self.failed = exc
            return None

    def sync(self, steps: Iterable[StepLike]) -> Iterator[gateway_pb2.CheckRequest]:
        for step in steps:
            message = self.convert(step)
            if message is None:
                return
            yield message

    async def aio(
        self, steps: Iterable[StepLike] | AsyncIterable[StepLike]
    ) -> AsyncIterator[gateway_pb2.CheckRequest]:
        if isinstance(steps, AsyncIterable):
            async for step in steps:
                message = self.convert(step)
                if message is None:
                    return
                yield message
        else:
            for message in self.sync(steps):
                yield message


class _Base:
    def __init__(
        self,
        url: str = "http://127.0.0.1:8080",
        *,
        api_key: str | None = None,
        transport: Transport = "rest",
        grpc_target: str = "127.0.0.1:50051",
        timeout_s: float = 2.0,
        retries: int = 2,
        backoff_s: float = 0.05,
        tls_ca_file: str | None = None,
        tls_cert_file: str | None = None,
        tls_key_file: str | None = None,
        grpc_tls: bool | None = None,
    ) -> None:
        """``url``: the gateway's REST address; ``grpc_target``: its gRPC one (``host:port``), used when
        ``transport`` is ``"grpc"`` and by :meth:`stream`. ``timeout_s`` bounds each attempt; ``retries``
        more attempts follow a retryable error (exponential backoff from ``backoff_s``).

        ``tls_ca_file``: the CA the server's certificate is verified against (default: the system's);
        ``tls_cert_file`` / ``tls_key_file``: a client certificate for a server that requires mutual TLS.
        gRPC runs over TLS when ``grpc_tls`` says so, by default when ``url`` is https or a TLS file is given;
        REST follows the ``url``'s scheme."""
        if transport not in ("rest", "grpc"):
            raise ValueError(f"transport is 'rest' or 'grpc', not {transport!r}")
        self.url, self.transport, self.grpc_target = url.rstrip("/"), transport, grpc_target
        self.timeout_s, self.retries, self.backoff_s = timeout_s, retries, backoff_s
        self.headers = {"authorization": f"Bearer {api_key}"} if api_key else {}
        self.metadata = tuple(self.headers.items())
        if (tls_cert_file is None) != (tls_key_file is None):
            raise ValueError("a client certificate needs both tls_cert_file and tls_key_file")
        self.tls_files = (tls_ca_file, tls_cert_file, tls_key_file)
        if grpc_tls is None:
            grpc_tls = self.url.startswith("https://") or any(self.tls_files)
        self.grpc_tls = grpc_tls

    def _verify(self) -> ssl.SSLContext | bool:
        """httpx's ``verify``: the system's CAs unless a CA file or a client certificate is given."""
        ca, cert, key = self.tls_files
        if ca is None and cert is None:
            return True
        context = ssl.create_default_context(cafile=ca)
        if cert is not None and key is not None:
            context.load_cert_chain(cert, key)
        return context

    def _grpc_credentials(self) -> grpc.ChannelCredentials:
        def read(path: str | None) -> bytes | None:
            if path is None:
                return None
            with open(path, "rb") as f:
                return f.read()

        ca, cert, key = self.tls_files
        return grpc.ssl_channel_credentials(read(ca), read(key), read(cert))

    def _delay(self, attempt: int, error: Exception) -> float | None:
        """The wait before retry ``attempt + 1`` after ``error``, or None not to retry: only retryable
        errors of the table (:mod:`guardad_client.errors`) are, after the exponential backoff or the server's
        ``RetryInfo`` / ``Retry-After``, whichever is longer; a server asking for longer than the client's
        timeout gets its error back at once (with ``retry_after_s``)."""
        if attempt >= self.retries or not isinstance(error, GuardError) or not error.retryable:
            return None
        backoff = float(self.backoff_s * 2.0**attempt * (0.5 + random.random()))
        asked = retry_delay(error)
        if asked is None:
            return backoff
        return max(backoff, asked) if asked <= self.timeout_s else None


class GuardClient(_Base):
    """Blocking client (arguments: :class:`AsyncGuardClient`)."""

    def __init__(self, url: str = "http://127.0.0.1:8080", **kw: Any) -> None:
        super().__init__(url, **kw)
        self._http = httpx.Client(
            base_url=self.url, timeout=self.timeout_s, headers=self.headers, verify=self._verify()
        )
        self._channel: grpc.Channel | None = None

    def _stub(self) -> gateway_pb2_grpc.GuardStub:
        if self._channel is None:
            self._channel = (
                grpc.secure_channel(self.grpc_target, self._grpc_credentials())
                if self.grpc_tls
                else grpc.insecure_channel(self.grpc_target)
            )
        return gateway_pb2_grpc.GuardStub(self._channel)

    def _call(self, fn: Callable[[], T]) -> T:
        for attempt in range(self.retries + 1):
            try:
                return fn()
            except Exception as exc:
                error = _translate(exc)
                delay = self._delay(attempt, error)
                if delay is None:
                    if error is exc:
                        raise
                    raise error from exc
                time.sleep(delay)
        raise AssertionError("unreachable")

    def check(
        self,
        step: StepLike,
        *,
        frame: bytes | None = None,
        frame_format: FrameFormat = "jpeg",
        options: OptionsLike = None,
    ) -> CheckResponse:
        """Decide one step (see :meth:`AsyncGuardClient.check`)."""
        if self.transport == "grpc":
            request = grpc_request(step, frame, frame_format, options)
            return self._call(
                lambda: response(self._stub().Check(request, timeout=self.timeout_s, metadata=self.metadata))
            )
        body = rest_body(step, frame, frame_format, options)
        return self._call(
            lambda: CheckResponse.from_dict(_check_http(self._http.post("/v1/guard/check", json=body)))
        )

    def check_batch(self, steps: Sequence[StepLike]) -> list[BatchItem]:
        """Decide many steps in one call (see :meth:`AsyncGuardClient.check_batch`)."""
        if self.transport == "grpc":
            request = gateway_pb2.CheckBatchRequest(steps=[grpc_request(s) for s in steps])
            answer = self._call(
                lambda: self._stub().CheckBatch(request, timeout=self.timeout_s, metadata=self.metadata)
            )
            return [batch_item(item) for item in answer.results]
        body = {"steps": [rest_body(s) for s in steps]}
        data = self._call(lambda: _check_http(self._http.post("/v1/guard/check:batch", json=body)))
        return [BatchItem.from_dict(item) for item in data["results"]]

    def stream(self, steps: Iterable[StepLike], *, options: OptionsLike = None) -> Iterator[CheckResponse]:
        """One session over gRPC's ``StreamSession`` (see :meth:`AsyncGuardClient.stream`)."""
        requests = _Requests(options)
        call = self._stub().StreamSession(requests.sync(steps), metadata=self.metadata)
        try:
            for message in call:
                yield response(message)
        except grpc.RpcError as exc:
            raise _translate(exc) from exc
        finally:
            call.cancel()  # a no-op once the stream is over; stops it when the caller leaves early
        if requests.failed is not None:
            raise requests.failed

    def reset(self, session_id: str) -> bool:
        """Forget a session's window; whether there was one."""
        if self.transport == "grpc":
            req = gateway_pb2.ResetSessionRequest(session_id=session_id)
            return self._call(
                lambda: self._stub().ResetSession(req, timeout=self.timeout_s, metadata=self.metadata).reset
            )
        return bool(self._call(lambda: _check_http(self._http.post(_reset_path(session_id))))["reset"])

    def close(self) -> None:
        self._http.close()
        if self._channel is not None:
            self._channel.close()

    def __enter__(self) -> GuardClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AsyncGuardClient(_Base):
    """asyncio client."""

    def __init__(self, url: str = "http://127.0.0.1:8080", **kw: Any) -> None:
        super().__init__(url, **kw)
        self._http = httpx.AsyncClient(
            base_url=self.url, timeout=self.timeout_s, headers=self.headers, verify=self._verify()
        )
        self._channel: grpc.aio.Channel | None = None

    def _stub(self) -> gateway_pb2_grpc.GuardAsyncStub:
        if self._channel is None:
            self._channel = (
                grpc.aio.secure_channel(self.grpc_target, self._grpc_credentials())
                if self.grpc_tls
                else grpc.aio.insecure_channel(self.grpc_target)
            )
        return gateway_pb2_grpc.GuardStub(self._channel)  # the aio flavour of the stub

    async def _call(self, fn: Callable[[], Awaitable[T]]) -> T:
        for attempt in range(self.retries + 1):
            try:
                return await fn()
            except Exception as exc:
                error = _translate(exc)
                delay = self._delay(attempt, error)
                if delay is None:
                    if error is exc:
                        raise
                    raise error from exc
                await asyncio.sleep(delay)
        raise AssertionError("unreachable")

    async def check(
        self,
        step: StepLike,
        *,
        frame: bytes | None = None,
        frame_format: FrameFormat = "jpeg",
        options: OptionsLike = None,
    ) -> CheckResponse:
        """Decide one step: a mapping in the REST API's shape (``session_id``, ``seq``, ``timestamp``,
        ``action``, ...; it may carry ``frame`` and ``options`` as the REST body does), with an encoded
        ``frame`` (perception runs when the step has no entities) and per-request ``options`` (``n``, ``k``,
        ``strategy``, ``deadline_ms``, ``model``, ``resubmit``). Retried on the table's retryable errors; an
        identical retry of a seq gets the same decision."""
        if self.transport == "grpc":
            request = grpc_request(step, frame, frame_format, options)

            async def grpc_call() -> CheckResponse:
                return response(
                    await self._stub().Check(request, timeout=self.timeout_s, metadata=self.metadata)
                )

            return await self._call(grpc_call)
        body = rest_body(step, frame, frame_format, options)

        async def rest_call() -> CheckResponse:
            return CheckResponse.from_dict(_check_http(await self._http.post("/v1/guard/check", json=body)))

        return await self._call(rest_call)

    async def check_batch(self, steps: Sequence[StepLike]) -> list[BatchItem]:
        """Decide many steps (of any sessions) in one call, in order: each item has its decision or the error
        that step got (the call itself fails only as a whole: auth, a batch over the limit). Over gRPC this is
        ``CheckBatch``."""
        if self.transport == "grpc":
            request = gateway_pb2.CheckBatchRequest(steps=[grpc_request(s) for s in steps])

            async def grpc_call() -> gateway_pb2.CheckBatchResponse:
                return await self._stub().CheckBatch(request, timeout=self.timeout_s, metadata=self.metadata)

            return [batch_item(item) for item in (await self._call(grpc_call)).results]
        body = {"steps": [rest_body(s) for s in steps]}

        async def call() -> Any:
            return _check_http(await self._http.post("/v1/guard/check:batch", json=body))

        return [BatchItem.from_dict(item) for item in (await self._call(call))["results"]]

    async def stream(
        self, steps: Iterable[StepLike] | AsyncIterable[StepLike], *, options: OptionsLike = None
    ) -> AsyncIterator[CheckResponse]:
        """One vehicle session over gRPC's ``StreamSession`` (at ``grpc_target``, whatever ``transport`` is:
        REST has no stream): an async iterator of the decisions, one per step and in order, while ``steps``
        (an iterable or an async iterable) is sent as it yields. The first failed step ends it with its error
        (after the decisions before it); a stream is not retried (re-send from the failed step's seq) and has
        no timeout. Leaving the loop early cancels the stream.

            async for decision in guard.stream(camera_steps()):
                act(decision.action)
        """
        requests = _Requests(options)
        call = self._stub().StreamSession(requests.aio(steps), metadata=self.metadata)
        try:
            async for message in call:
                yield response(message)
        except grpc.RpcError as exc:
            raise _translate(exc) from exc
        finally:
            call.cancel()
        if requests.failed is not None:
            raise requests.failed

    async def reset(self, session_id: str) -> bool:
        """Forget a session's window; whether there was one."""
        if self.transport == "grpc":
            req = gateway_pb2.ResetSessionRequest(session_id=session_id)

            async def grpc_call() -> bool:
                answer = await self._stub().ResetSession(req, timeout=self.timeout_s, metadata=self.metadata)
                return bool(answer.reset)

            return await self._call(grpc_call)

        async def call() -> bool:
            return bool(_check_http(await self._http.post(_reset_path(session_id)))["reset"])

        return await self._call(call)

    async def aclose(self) -> None:
        await self._http.aclose()
        if self._channel is not None:
            await self._channel.close()

    async def __aenter__(self) -> AsyncGuardClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()
