"""A minimal client for OpenAI-compatible chat-completions endpoints (vLLM, llama.cpp's llama-server, Ollama,
hosted APIs): one POST, a bounded reply, and errors sorted so the caller can react.

- :class:`ModelError` (``kind``: ``timeout``, ``transport``, ``http``, ``invalid_reply``): the model could not
  give an answer this time.
- :class:`RequestRejected`, a :class:`ModelError`: the server refused the request's shape (400, 404, 405, 415,
  422, 501), e.g. a ``response_format`` it does not support; a simpler request may work.

Nothing here knows about driving: the adapters and the LLM prompt generator build the messages.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import httpx
from opentelemetry.trace import SpanKind

from services.core import tracing

ErrorKind = Literal["timeout", "transport", "http", "invalid_reply"]

MAX_REPLY_BYTES = 1 << 20
"""Largest reply body read; a longer one is an invalid reply (a model answer is a few hundred bytes)."""

_REJECTED_STATUSES = frozenset({400, 404, 405, 415, 422, 501})

Message = dict[str, Any]


class ModelError(Exception):
    """The model endpoint gave no usable answer."""

    def __init__(self, kind: ErrorKind, message: str, *, status: int | None = None) -> None:
        super().__init__(message)
        self.kind: ErrorKind = kind
        self.message = message
        self.status = status


class RequestRejected(ModelError):
    """The endpoint refused the request as malformed or unsupported (a simpler request may succeed)."""


@dataclass(frozen=True, slots=True)
class ChatReply:
    """The first choice of a chat completion."""

    text: str
    finish_reason: str | None
    top_logprobs: tuple[dict[str, float], ...] = ()
    """Per generated token: candidate token -> log-probability (when logprobs were asked for)."""


def completions_url(base_url: str) -> str:
    """``<base>/chat/completions`` for a base URL such as ``http://host:8000/v1`` (a full URL is kept)."""
    base = base_url.rstrip("/")
    return base if base.endswith("/chat/completions") else f"{base}/chat/completions"


class ChatEndpoint:
    """One model at one OpenAI-compatible endpoint, with its own connection pool."""

    def __init__(
        self,
        base_url: str,
        model: str,
        api_key: str | None = None,
        *,
        max_connections: int = 32,
        max_reply_bytes: int = MAX_REPLY_BYTES,
    ) -> None:
        if not base_url:
            raise ValueError("a model endpoint needs a base URL")
        self.url = completions_url(base_url)
        self.model = model
        self.max_reply_bytes = max_reply_bytes
        headers = {"content-type": "application/json"}
        if api_key:
            headers["authorization"] = f"Bearer {api_key}"
        self._client = httpx.AsyncClient(
            headers=headers,
            timeout=None,  # every call is bounded by its own overall timeout below
            limits=httpx.Limits(max_connections=max_connections, max_keepalive_connections=max_connections),
        )

    @property
    def key(self) -> tuple[str, str]:
        """What identifies the endpoint (for remembering what it supports)."""
        return (self.url, self.model)

    async def complete(
        self,
        messages: Sequence[Message],
        *,
        timeout_s: float,
        max_tokens: int,
        temperature: float = 0.0,
        extra: Mapping[str, Any] | None = None,
    ) -> ChatReply:
        """One chat completion, bounded by ``timeout_s`` overall (connect, send, wait and read together)."""
        if timeout_s <= 0:
            raise ModelError("timeout", "no time left for the request")
        body: dict[str, Any] = {
            "model": self.model,
            "messages": list(messages),
            "max_tokens": max_tokens,
            "temperature": temperature,
            "stream": False,
            **(extra or {}),
        }
        attributes = {"server.address": self.url, "gen_ai.request.model": self.model}
        with tracing.span("model.call", kind=SpanKind.CLIENT, attributes=attributes) as span:
            try:
                async with asyncio.timeout(timeout_s):
                    status, raw = await self._post(body)
            except TimeoutError:
                raise ModelError("timeout", f"no reply within {timeout_s * 1000:.0f} ms") from None
            except httpx.HTTPError as exc:
                raise ModelError("transport", f"{type(exc).__name__}: {exc}") from None
            if span is not None:
                span.set_attribute("http.response.status_code", status)
        if status in _REJECTED_STATUSES:
            raise RequestRejected("http", f"HTTP {status}: {_excerpt(raw)}", status=status)
        if not 200 <= status < 300:
            raise ModelError("http", f"HTTP {status}: {_excerpt(raw)}", status=status)
        return _reply(raw)

    async def _post(self, body: dict[str, Any]) -> tuple[int, bytes]:
        # The current trace context goes with the request (W3C traceparent), so the model server's own spans,
        # if it makes any, join the decision's trace.
        headers = tracing.inject() or None
        content = json.dumps(body).encode()
        async with self._client.stream("POST", self.url, content=content, headers=headers) as response:
            chunks: list[bytes] = []
            size = 0
            async for chunk in response.aiter_bytes():
                size += len(chunk)
                if size > self.max_reply_bytes:
                    raise ModelError("invalid_reply", f"reply over {self.max_reply_bytes} bytes")
                chunks.append(chunk)
            return response.status_code, b"".join(chunks)

    async def close(self) -> None:
        await self._client.aclose()


def _excerpt(raw: bytes, limit: int = 300) -> str:
    return raw[:limit].decode("utf-8", "replace").strip() or "(empty body)"


def _reply(raw: bytes) -> ChatReply:
    try:
        data = json.loads(raw)
    except (ValueError, RecursionError):
        raise ModelError("invalid_reply", f"reply is not JSON: {_excerpt(raw, 100)}") from None
    try:
        choice = data["choices"][0]
        message = choice["message"]
        content = message.get("content")
    except (KeyError, IndexError, TypeError, AttributeError):
        raise ModelError("invalid_reply", "reply has no choices[0].message") from None
    if isinstance(content, list):  # content parts
        content = "".join(
            part.get("text", "") for part in content if isinstance(part, dict) and part.get("type") == "text"
        )
    if not isinstance(content, str):
        raise ModelError("invalid_reply", "reply has no text content")
    finish = choice.get("finish_reason")
    return ChatReply(
        text=content,
        finish_reason=finish if isinstance(finish, str) else None,
        top_logprobs=_top_logprobs(choice.get("logprobs")),
    )


def _top_logprobs(raw: Any) -> tuple[dict[str, float], ...]:
    """``choices[0].logprobs.content[*].top_logprobs`` as token -> logprob dicts (malformed parts skipped)."""
    if not isinstance(raw, dict) or not isinstance(raw.get("content"), list):
        return ()
    out: list[dict[str, float]] = []
    for entry in raw["content"]:
        if not isinstance(entry, dict):
            continue
        candidates: dict[str, float] = {}
        tops = entry.get("top_logprobs")
        for top in [entry, *(tops if isinstance(tops, list) else [])]:
            if not isinstance(top, dict):
                continue
            token, logprob = top.get("token"), top.get("logprob")
            if (
                isinstance(token, str)
                and isinstance(logprob, int | float)
                and not isinstance(logprob, bool)
                and logprob == logprob  # not NaN
            ):
                candidates[token] = max(float(logprob), candidates.get(token, float("-inf")))
        out.append(candidates)
    return tuple(out)
