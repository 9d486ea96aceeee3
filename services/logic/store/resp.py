"""A minimal pipelined Redis client for the hot paths: the window store (one read or append per step) and the
inspector's batched history writes.

One TCP connection per process; every command is written at once and replies are matched to callers in
order (Redis answers a connection's commands in the order it receives them), so concurrent steps share the
connection without a pool, locks or per-command round-trip waits. hiredis parses replies and packs commands.

Failure model, kept deliberately simple: any error on the connection (refused, reset, a reply that does not
come within the timeout) closes it and fails every command in flight with :class:`RespUnavailable`; the next
command opens a new connection. A command may still have run on the server when its caller saw a timeout,
which is why the store's appends are idempotent (same seq and digest -> DUPLICATE).

Only plain ``redis://host:port/db`` URLs (optionally with username/password) are handled here; TLS, Unix
sockets, Sentinel and Cluster go through redis-py (see :class:`~services.logic.store.RedisWindowStore`).
"""

from __future__ import annotations

import asyncio
import hashlib
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import unquote, urlparse

import hiredis

Arg = bytes | str | int | float


def _pack(args: tuple[Arg, ...]) -> bytes:
    packed: bytes = hiredis.pack_command(args)  # type: ignore[arg-type]  # the stub types a one-element tuple
    return packed


@dataclass(frozen=True, slots=True)
class LuaScript:
    """A Lua script, run by its SHA-1 (EVALSHA) and loaded when the server does not know it."""

    source: str
    sha: str = field(init=False)

    def __post_init__(self) -> None:
        digest = hashlib.sha1(self.source.encode()).hexdigest()  # noqa: S324 - Redis names scripts by SHA-1
        object.__setattr__(self, "sha", digest)


ScriptCall = tuple[LuaScript, Sequence[Arg], Sequence[Arg]]  # script, keys, args


def _evalsha(call: ScriptCall) -> tuple[Arg, ...]:
    script, keys, args = call
    return ("EVALSHA", script.sha, len(keys), *keys, *args)


class RespUnavailable(Exception):
    """The server cannot be reached, or did not answer in time (the caller degrades)."""


class RespError(Exception):
    """An error reply from the server (``-ERR ...``); ``code`` is its first word (NOSCRIPT, LOADING ...)."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.code = message.split(" ", 1)[0]


class _Connection(asyncio.Protocol):
    """One connection: commands in flight in send order, each with its deadline.

    Every command has the same timeout, so the oldest one in flight is always the next to expire: one timer,
    armed for the oldest deadline, bounds them all (a timer per command was a measured share of the CPU)."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.transport: asyncio.Transport | None = None
        self.pending: deque[tuple[asyncio.Future[Any], float]] = deque()
        self.reader = hiredis.Reader()
        self.lost: BaseException | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._loop = asyncio.get_running_loop()

    def send(self, packed: bytes, count: int = 1) -> list[asyncio.Future[Any]]:
        """Write ``count`` packed commands at once; a future per reply, in order."""
        assert self.transport is not None
        deadline = self._loop.time() + self.timeout_s
        futures: list[asyncio.Future[Any]] = [self._loop.create_future() for _ in range(count)]
        self.pending.extend((future, deadline) for future in futures)
        self.transport.write(packed)
        if self._timer is None:
            self._timer = self._loop.call_at(self.pending[0][1], self._expire)
        return futures

    def _expire(self) -> None:
        self._timer = None
        if not self.pending:
            return
        if self.pending[0][1] <= self._loop.time():
            self.abort(RespUnavailable(f"no reply from redis within {self.timeout_s} s"))
        else:
            self._timer = self._loop.call_at(self.pending[0][1], self._expire)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport

    def data_received(self, data: bytes) -> None:
        try:
            self.reader.feed(data)
            while (reply := self.reader.gets()) is not False:
                if not self.pending:
                    raise RespUnavailable("a reply nobody asked for (protocol out of step)")
                future, _ = self.pending.popleft()
                if not future.done():
                    future.set_result(reply)
        except (hiredis.ProtocolError, RespUnavailable) as exc:
            self.abort(RespUnavailable(f"redis protocol error: {exc}"))

    def connection_lost(self, exc: Exception | None) -> None:
        self.abort(RespUnavailable(f"redis connection lost: {exc or 'closed by the server'}"))

    def abort(self, error: BaseException) -> None:
        """Close the connection and fail every command in flight (their order can no longer be trusted)."""
        if self.lost is None:
            self.lost = error
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        while self.pending:
            future, _ = self.pending.popleft()
            if not future.done():
                future.set_exception(error)
        if self.transport is not None and not self.transport.is_closing():
            self.transport.abort()


class PipelinedRedis:
    """``await client.execute("ZRANGE", key, 0, -1)``: one pipelined connection, opened on first use."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        db: int = 0,
        username: str | None = None,
        password: str | None = None,
        timeout_s: float,
        connect_timeout_s: float | None = None,
    ) -> None:
        self.host, self.port, self.db = host, port, db
        self._auth = (username, password)
        self.timeout_s = timeout_s
        self.connect_timeout_s = connect_timeout_s if connect_timeout_s is not None else timeout_s
        self._conn: _Connection | None = None
        self._connecting: asyncio.Task[_Connection] | None = None
        self._closed = False

    @classmethod
    def from_url(
        cls, url: str, *, timeout_s: float, connect_timeout_s: float | None = None
    ) -> PipelinedRedis | None:
        """A client for a plain ``redis://`` URL; None for anything else (TLS, Unix socket, query options)."""
        parsed = urlparse(url)
        if parsed.scheme != "redis" or parsed.query or not parsed.hostname:
            return None
        path = parsed.path.lstrip("/")
        if path and not path.isdigit():
            return None
        return cls(
            parsed.hostname,
            parsed.port or 6379,
            db=int(path or 0),
            username=unquote(parsed.username) if parsed.username else None,
            password=unquote(parsed.password) if parsed.password else None,
            timeout_s=timeout_s,
            connect_timeout_s=connect_timeout_s,
        )

    async def execute(self, *args: Arg) -> Any:
        """Send one command and wait for its reply (at most ``timeout_s``). Error replies raise
        :class:`RespError`; an unreachable or silent server raises :class:`RespUnavailable`."""
        return await self._send(await self._connection(), args)

    async def run_script(self, script: LuaScript, keys: Sequence[Arg], args: Sequence[Arg]) -> Any:
        """EVALSHA ``script``; when the server lost its scripts (restart, failover: nothing ran), load it and
        run it once more."""
        try:
            return await self.execute("EVALSHA", script.sha, len(keys), *keys, *args)
        except RespError as exc:
            if exc.code != "NOSCRIPT":
                raise
        await self.execute("SCRIPT", "LOAD", script.source)
        return await self.execute("EVALSHA", script.sha, len(keys), *keys, *args)

    async def run_scripts(self, calls: Sequence[ScriptCall]) -> list[Any]:
        """Several script calls in one round trip, in order; an error reply comes back in its call's place.
        Calls answered NOSCRIPT did not run: their scripts are loaded and they are sent once more."""
        replies = await self.execute_many([_evalsha(c) for c in calls])
        missing = [i for i, r in enumerate(replies) if isinstance(r, RespError) and r.code == "NOSCRIPT"]
        if missing:
            for script in {calls[i][0] for i in missing}:
                await self.execute("SCRIPT", "LOAD", script.source)
            again = await self.execute_many([_evalsha(calls[i]) for i in missing])
            for i, reply in zip(missing, again, strict=True):
                replies[i] = reply
        return replies

    async def _connection(self) -> _Connection:
        if self._conn is not None and self._conn.lost is None:
            return self._conn
        return await self._connect()

    async def _send(self, conn: _Connection, args: tuple[Arg, ...]) -> Any:
        if conn.lost is not None:
            raise RespUnavailable(str(conn.lost))
        # The connection's timer fails the future (RespUnavailable) if no reply comes within timeout_s.
        (future,) = conn.send(_pack(args))
        reply = await future
        if isinstance(reply, hiredis.ReplyError):
            raise RespError(str(reply))
        return reply

    async def execute_many(self, commands: Sequence[tuple[Arg, ...]]) -> list[Any]:
        """Send several commands in one write and wait for all their replies (at most ``timeout_s``); an
        error reply comes back as a :class:`RespError` in its command's place. Raises
        :class:`RespUnavailable` as :meth:`execute` does."""
        if not commands:
            return []
        conn = await self._connection()
        if conn.lost is not None:
            raise RespUnavailable(str(conn.lost))
        futures = conn.send(b"".join(_pack(c) for c in commands), len(commands))
        replies = await asyncio.gather(*futures)
        return [RespError(str(r)) if isinstance(r, hiredis.ReplyError) else r for r in replies]

    async def _connect(self) -> _Connection:
        if self._closed:
            raise RespUnavailable("client closed")
        # Concurrent callers share one connection attempt.
        if self._connecting is None or self._connecting.done():
            self._connecting = asyncio.ensure_future(self._open())
        try:
            conn = await asyncio.shield(self._connecting)
        except (OSError, TimeoutError, RespError) as exc:
            raise RespUnavailable(f"cannot connect to redis at {self.host}:{self.port}: {exc!r}") from exc
        self._conn = conn
        return conn

    async def _open(self) -> _Connection:
        loop = asyncio.get_running_loop()
        async with asyncio.timeout(self.connect_timeout_s):
            _, conn = await loop.create_connection(lambda: _Connection(self.timeout_s), self.host, self.port)
            try:
                username, password = self._auth
                if password is not None:
                    await self._send(conn, ("AUTH", username, password) if username else ("AUTH", password))
                if self.db:
                    await self._send(conn, ("SELECT", self.db))
            except BaseException:
                conn.abort(RespUnavailable("connection set-up failed"))
                raise
        return conn

    async def close(self) -> None:
        self._closed = True
        if self._connecting is not None and not self._connecting.done():
            self._connecting.cancel()
        if self._conn is not None:
            self._conn.abort(RespUnavailable("client closed"))
            self._conn = None
