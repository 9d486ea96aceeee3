"""The clients. One request-building core; two transports (REST via httpx, gRPC via grpcio)."""

from __future__ import annotations

import asyncio
import base64
import random
import ssl
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import Any, Literal, TypeVar
from urllib.parse import quote

import grpc
import grpc.aio
import httpx

from clients.python._errors import from_grpc, from_http, retry_delay
from services.core.domain import Step
from services.core.errors import GuardError, NotReady
from services.core.wire import decision_from_proto, step_to_proto
from services.gateway.schema import BatchItem, CheckOptions, CheckResponse
from services.proto_gen.guardad.v1 import gateway_pb2, gateway_pb2_grpc

T = TypeVar("T")
Transport = Literal["rest", "grpc"]
StepLike = Step | Mapping[str, Any]
OptionsLike = CheckOptions | Mapping[str, Any] | None


def _step(step: StepLike) -> Step:
    return step if isinstance(step, Step) else Step.model_validate(step)


def _options(options: OptionsLike) -> CheckOptions:
    if options is None:
        return CheckOptions()
    return options if isinstance(options, CheckOptions) else CheckOptions.model_validate(options)


def _rest_body(step: StepLike, frame: bytes | None, fmt: str, options: OptionsLike) -> dict[str, Any]:
    body: dict[str, Any] = _step(step).model_dump(mode="json", by_alias=True, exclude_none=True)
    if frame is not None:
        body["frame"] = {f"{fmt}_b64": base64.b64encode(frame).decode()}
    opts = _options(options).model_dump(exclude_none=True, exclude_defaults=True)
    if opts:
        body["options"] = opts
    return body


def _grpc_request(
    step: StepLike, frame: bytes | None, fmt: str, options: OptionsLike
) -> gateway_pb2.CheckRequest:
    o = _options(options)
    message = gateway_pb2.CheckRequest(step=step_to_proto(_step(step)))
    if frame is not None:
        message.frame.CopyFrom(gateway_pb2.Frame(**{fmt: frame}))
    opts = message.options
    for name in ("n", "k", "strategy", "deadline_ms", "model"):
        value = getattr(o, name)
        if value is not None:
            setattr(opts, name, value)
    opts.resubmit = o.resubmit
    return message


def _response(message: gateway_pb2.CheckResponse) -> CheckResponse:
    decision = decision_from_proto(message.decision)
    return CheckResponse(**decision.model_dump(), trace_id=message.trace_id)


def _check_http(response: httpx.Response) -> Any:
    if response.status_code >= 400:
        try:
            body = response.json()
        except ValueError:
            body = response.text
        raise from_http(response.status_code, body, response.headers)
    return response.json()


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
        """``tls_ca_file``: the CA the server's certificate is verified against (default: the system's);
        ``tls_cert_file`` / ``tls_key_file``: a client certificate for a server that requires mutual TLS.
        gRPC runs over TLS when ``grpc_tls`` says so, by default when ``url`` is https or a TLS file is given;
        REST follows the ``url``'s scheme."""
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
        errors of the table (:mod:`services.core.errors`) are, after the exponential backoff or the server's
        ``RetryInfo`` / ``Retry-After``, whichever is longer; a server asking for longer than the client's
        timeout gets its error back at once (with ``retry_after_s``)."""
        if attempt >= self.retries or not isinstance(error, GuardError) or not error.retryable:
            return None
        backoff = float(self.backoff_s * 2.0**attempt * (0.5 + random.random()))
        asked = retry_delay(error)
        if asked is None:
            return backoff
        return max(backoff, asked) if asked <= self.timeout_s else None

    @staticmethod
    def _translate(exc: Exception) -> Exception:
        if isinstance(exc, httpx.TransportError):
            return NotReady(f"cannot reach the guard: {exc!r}")
        if isinstance(exc, grpc.RpcError):
            return from_grpc(exc)
        return exc


class GuardClient(_Base):
    """Blocking client."""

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
                error = self._translate(exc)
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
        frame_format: str = "jpeg",
        options: OptionsLike = None,
    ) -> CheckResponse:
        if self.transport == "grpc":
            request = _grpc_request(step, frame, frame_format, options)
            return self._call(
                lambda: _response(self._stub().Check(request, timeout=self.timeout_s, metadata=self.metadata))
            )
        body = _rest_body(step, frame, frame_format, options)
        return self._call(
            lambda: CheckResponse.model_validate(_check_http(self._http.post("/v1/guard/check", json=body)))
        )

    def check_batch(self, steps: Sequence[StepLike]) -> list[BatchItem]:
        body = {"steps": [_rest_body(s, None, "jpeg", None) for s in steps]}
        data = self._call(lambda: _check_http(self._http.post("/v1/guard/check:batch", json=body)))
        return [BatchItem.model_validate(item) for item in data["results"]]

    def reset(self, session_id: str) -> bool:
        if self.transport == "grpc":
            req = gateway_pb2.ResetSessionRequest(session_id=session_id)
            return self._call(
                lambda: self._stub().ResetSession(req, timeout=self.timeout_s, metadata=self.metadata).reset
            )
        return bool(
            self._call(
                lambda: _check_http(self._http.post(f"/v1/sessions/{quote(session_id, safe='')}:reset"))
            )["reset"]
        )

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
                error = self._translate(exc)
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
        frame_format: str = "jpeg",
        options: OptionsLike = None,
    ) -> CheckResponse:
        if self.transport == "grpc":
            request = _grpc_request(step, frame, frame_format, options)

            async def grpc_call() -> CheckResponse:
                return _response(
                    await self._stub().Check(request, timeout=self.timeout_s, metadata=self.metadata)
                )

            return await self._call(grpc_call)
        body = _rest_body(step, frame, frame_format, options)

        async def rest_call() -> CheckResponse:
            return CheckResponse.model_validate(
                _check_http(await self._http.post("/v1/guard/check", json=body))
            )

        return await self._call(rest_call)

    async def check_batch(self, steps: Sequence[StepLike]) -> list[BatchItem]:
        body = {"steps": [_rest_body(s, None, "jpeg", None) for s in steps]}

        async def call() -> Any:
            return _check_http(await self._http.post("/v1/guard/check:batch", json=body))

        data = await self._call(call)
        return [BatchItem.model_validate(item) for item in data["results"]]

    async def reset(self, session_id: str) -> bool:
        if self.transport == "grpc":
            req = gateway_pb2.ResetSessionRequest(session_id=session_id)

            async def grpc_call() -> bool:
                return bool(
                    (
                        await self._stub().ResetSession(req, timeout=self.timeout_s, metadata=self.metadata)
                    ).reset
                )

            return await self._call(grpc_call)

        async def call() -> bool:
            return bool(
                _check_http(await self._http.post(f"/v1/sessions/{quote(session_id, safe='')}:reset"))[
                    "reset"
                ]
            )

        return await self._call(call)

    async def aclose(self) -> None:
        await self._http.aclose()
        if self._channel is not None:
            await self._channel.close()

    async def __aenter__(self) -> AsyncGuardClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()
