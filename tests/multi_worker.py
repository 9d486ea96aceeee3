"""Asking a multi-worker server (``GUARDAD_WORKERS`` > 1) which rules each worker runs: every request on a fresh
connection, so the kernel spreads them over the workers (SO_REUSEPORT)."""

from __future__ import annotations

import asyncio
import subprocess
import time

import httpx

FRESH_CONNECTIONS = httpx.Limits(max_keepalive_connections=0)


async def versions(
    client: httpx.AsyncClient, path: str, n: int, headers: dict[str, str] | None = None
) -> set[str]:
    """The rules versions ``n`` requests to ``path`` were answered with."""
    return {(await client.get(path, headers=headers)).json()["version"] for _ in range(n)}


async def settle(
    client: httpx.AsyncClient,
    path: str,
    want: str,
    server: subprocess.Popen[bytes],
    timeout_s: float,
    *,
    headers: dict[str, str] | None = None,
    n: int = 16,
) -> set[str]:
    """Ask until every answer names ``want`` (or ``timeout_s`` passed): the versions last seen. Fails at once if the
    server exits; a server not listening yet counts as no answer."""
    deadline, seen = time.monotonic() + timeout_s, set[str]()
    while time.monotonic() < deadline:
        try:
            seen = await versions(client, path, n, headers)
        except httpx.TransportError:
            seen = set()
        if seen == {want}:
            break
        assert server.poll() is None, "the server exited"
        await asyncio.sleep(0.2)
    return seen
