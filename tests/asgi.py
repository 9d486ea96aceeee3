"""Calling an ASGI app in tests (and the benchmarks): one POST straight into the app, or the app served by a real
uvicorn on a free port."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

import uvicorn
from starlette.types import Message

from tests.redis_server import free_port


async def asgi_post(
    app: Any,
    chunks: list[bytes],
    headers: list[tuple[bytes, bytes]],
    on_send: Callable[[Message], None] | None = None,
) -> list[Message]:
    """One POST /v1/guard/check through the ASGI app with its body in ``chunks`` (chunked unless ``headers``
    give a content-length); the messages it sent, each passed to ``on_send`` first, as it is sent."""
    pending = [
        {"type": "http.request", "body": c, "more_body": i < len(chunks) - 1} for i, c in enumerate(chunks)
    ]
    sent: list[Message] = []

    async def receive() -> Message:
        return pending.pop(0) if pending else {"type": "http.disconnect"}

    async def send(message: Message) -> None:
        if on_send is not None:
            on_send(message)
        sent.append(message)

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/v1/guard/check",
        "raw_path": b"/v1/guard/check",
        "root_path": "",
        "query_string": b"",
        "headers": headers,
        "client": ("127.0.0.1", 1),
        "server": ("guard", 80),
    }
    await app(scope, receive, send)
    return sent


@asynccontextmanager
async def serving(app: Any) -> AsyncIterator[str]:
    """``app`` served by a real uvicorn on a free port of 127.0.0.1 for the block; its base URL."""
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    task = asyncio.create_task(server.serve())
    for _ in range(200):
        if server.started:
            break
        await asyncio.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        await task
