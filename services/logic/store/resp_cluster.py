"""The pipelined client (:mod:`.resp`) over a Redis Cluster: one pipelined connection per master, each command
sent to the master of its key's slot.

What redis-py's cluster client costs a decision on top of the standalone path is mostly its per-command layers
(a pooled connection, a command object, a response callback); here a command is packed once and written to the
node's one connection, as in standalone mode.

- **Slots**: the map comes from ``CLUSTER SLOTS`` (any node that answers, seeds first) and is read again after
  a redirection or a failed node. A key's slot is redis-py's ``key_slot`` (CRC16 of the hash tag, as Redis
  computes it).
- **Redirections**: ``MOVED`` (the slot has a new owner: the map is read again) and ``ASK`` (the slot is being
  migrated: ``ASKING`` first, on the target) are followed once each; the node that answers one has not run the
  command. Nothing else is retried: an unreachable node fails the call (:class:`~.resp.RespUnavailable`) and
  the next call reads the map again, which finds the promoted replica after a failover.
- Only plain ``redis://`` URLs (optionally with username and password); TLS goes through redis-py.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from typing import Any
from urllib.parse import unquote, urlparse

from redis.crc import key_slot as _key_slot

from services.logic.store.resp import (
    Arg,
    LuaScript,
    PipelinedRedis,
    RespError,
    RespUnavailable,
    ScriptCall,
    _evalsha,
)

SLOTS = 16384


def key_slot(key: Arg) -> int:
    """The cluster slot of ``key`` (Redis's ``CLUSTER KEYSLOT``)."""
    return int(_key_slot(key if isinstance(key, bytes) else str(key).encode()))


def _address(reply: Any) -> tuple[str, int]:
    host = reply[0].decode() if isinstance(reply[0], bytes) else str(reply[0])
    return host, int(reply[1])


class PipelinedCluster:
    """``await client.execute("ZRANGE", key, 0, -1)`` on the master of ``key``'s slot (see the module)."""

    def __init__(
        self,
        seeds: Sequence[tuple[str, int]],
        *,
        username: str | None = None,
        password: str | None = None,
        timeout_s: float,
        connect_timeout_s: float | None = None,
    ) -> None:
        if not seeds:
            raise ValueError("a cluster client needs at least one seed node")
        self._seeds = list(seeds)
        self._auth = (username, password)
        self.timeout_s = timeout_s
        self.connect_timeout_s = connect_timeout_s
        self._nodes: dict[tuple[str, int], PipelinedRedis] = {}
        self._owners: list[tuple[str, int] | None] = [None] * SLOTS
        self._masters: list[tuple[str, int]] = []
        self._stale = True
        self._refreshing: asyncio.Task[None] | None = None
        self._closed = False

    @classmethod
    def from_url(
        cls,
        url: str,
        seeds: Sequence[tuple[str, int]],
        *,
        timeout_s: float,
        connect_timeout_s: float | None = None,
    ) -> PipelinedCluster | None:
        """A client for the cluster of ``seeds`` with the credentials of a plain ``redis://`` URL; None for
        anything else (TLS, query options), which redis-py serves."""
        parsed = urlparse(url)
        if parsed.scheme != "redis" or parsed.query:
            return None
        return cls(
            seeds,
            username=unquote(parsed.username) if parsed.username else None,
            password=unquote(parsed.password) if parsed.password else None,
            timeout_s=timeout_s,
            connect_timeout_s=connect_timeout_s,
        )

    # --- the pipelined client's calls ------------------------------------------------------------------------
    async def execute(self, *args: Arg) -> Any:
        """One command, on the master of its key (``args[1]``); a keyless one (PING) on every master, the
        first reply returned."""
        if len(args) < 2:
            replies = await asyncio.gather(*(n.execute(*args) for n in await self._all_masters()))
            return replies[0]
        return await self._on_owner(args[1], lambda node: node.execute(*args), lambda: args, None)

    async def run_script(self, script: LuaScript, keys: Sequence[Arg], args: Sequence[Arg]) -> Any:
        """EVALSHA on the master of ``keys[0]`` (every key of a call shares a slot), loading the script there
        when that node does not know it."""
        return await self._on_owner(
            keys[0],
            lambda node: node.run_script(script, keys, args),
            lambda: _evalsha((script, keys, args)),
            script,
        )

    async def run_scripts(self, calls: Sequence[ScriptCall]) -> list[Any]:
        """Several script calls, one round trip per master involved (concurrently), replies in call order; an
        error reply comes back in its call's place."""
        groups: dict[tuple[str, int], list[int]] = {}
        owners = await self._owners_of([c[1][0] for c in calls])
        for i, owner in enumerate(owners):
            groups.setdefault(owner, []).append(i)
        replies: list[Any] = [None] * len(calls)

        async def one(owner: tuple[str, int], indexes: list[int]) -> None:
            got = await self._node(owner).run_scripts([calls[i] for i in indexes])
            for i, reply in zip(indexes, got, strict=True):
                if isinstance(reply, RespError) and reply.code in ("MOVED", "ASK"):
                    self._stale = True
                    call = calls[i]
                    try:
                        reply = await self.run_script(call[0], call[1], call[2])
                    except RespError as exc:
                        reply = exc
                replies[i] = reply

        try:
            await asyncio.gather(*(one(owner, indexes) for owner, indexes in groups.items()))
        except RespUnavailable:
            self._stale = True
            raise
        return replies

    async def close(self) -> None:
        self._closed = True
        if self._refreshing is not None and not self._refreshing.done():
            self._refreshing.cancel()
        nodes, self._nodes = list(self._nodes.values()), {}
        for node in nodes:
            await node.close()

    # --- routing ---------------------------------------------------------------------------------------------
    async def _on_owner(
        self, key: Arg, call: Any, command_of: Callable[[], tuple[Arg, ...]], script: LuaScript | None
    ) -> Any:
        """``call`` on the master of ``key``'s slot; ``command_of`` gives the command as sent, needed only to
        resend it after an ASK."""
        (owner,) = await self._owners_of([key])
        try:
            return await call(self._node(owner))
        except RespUnavailable:
            self._stale = True  # a failed master: the next call asks the cluster who serves its slots now
            raise
        except RespError as exc:
            if exc.code == "MOVED":
                self._stale = True
                moved = self._redirected(exc)
                self._owners[key_slot(key)] = moved
                return await call(self._node(moved))
            if exc.code == "ASK":
                # The slot is moving: this one command goes to the target, announced by ASKING (and the
                # script loaded there first if the target does not know it: NOSCRIPT ran nothing).
                target, command = self._node(self._redirected(exc)), command_of()
                reply = (await target.execute_many([("ASKING",), command]))[-1]
                if isinstance(reply, RespError) and reply.code == "NOSCRIPT" and script is not None:
                    await target.execute("SCRIPT", "LOAD", script.source)
                    reply = (await target.execute_many([("ASKING",), command]))[-1]
                if isinstance(reply, RespError):
                    raise reply from None
                return reply
            raise

    @staticmethod
    def _redirected(exc: RespError) -> tuple[str, int]:
        # "MOVED 3999 127.0.0.1:6381": the slot, then the node (IPv6 hosts keep their colons).
        host, _, port = str(exc).split(" ")[2].rpartition(":")
        return host, int(port)

    async def _owners_of(self, keys: Sequence[Arg]) -> list[tuple[str, int]]:
        if self._stale:
            await self._refresh()
        owners = []
        for key in keys:
            owner = self._owners[key_slot(key)]
            if owner is None:
                raise RespUnavailable(f"redis cluster: no node serves slot {key_slot(key)}")
            owners.append(owner)
        return owners

    async def _all_masters(self) -> list[PipelinedRedis]:
        if self._stale:
            await self._refresh()
        if not self._masters:
            raise RespUnavailable("redis cluster: no master known")
        return [self._node(m) for m in self._masters]

    def _node(self, address: tuple[str, int]) -> PipelinedRedis:
        node = self._nodes.get(address)
        if node is None:
            if self._closed:
                raise RespUnavailable("client closed")
            username, password = self._auth
            node = PipelinedRedis(
                address[0],
                address[1],
                username=username,
                password=password,
                timeout_s=self.timeout_s,
                connect_timeout_s=self.connect_timeout_s,
            )
            self._nodes[address] = node
        return node

    async def _refresh(self) -> None:
        # Concurrent callers share one reading of the map.
        if self._refreshing is None or self._refreshing.done():
            self._refreshing = asyncio.ensure_future(self._read_slots())
        await asyncio.shield(self._refreshing)

    async def _read_slots(self) -> None:
        known = [*self._masters, *self._seeds, *self._nodes]
        errors = []
        for address in dict.fromkeys(known):  # each once, in order
            try:
                ranges = await self._node(address).execute("CLUSTER", "SLOTS")
            except (RespUnavailable, RespError) as exc:
                errors.append(f"{address[0]}:{address[1]}: {exc}")
                continue
            owners: list[tuple[str, int] | None] = [None] * SLOTS
            masters: dict[tuple[str, int], None] = {}
            for start, end, master, *_replicas in ranges:
                owner = _address(master)
                if not owner[0]:  # a node may name itself by an empty host: the address it was reached at
                    owner = (address[0], owner[1])
                masters[owner] = None
                owners[int(start) : int(end) + 1] = [owner] * (int(end) - int(start) + 1)
            self._owners, self._masters, self._stale = owners, list(masters), False
            return
        raise RespUnavailable(f"redis cluster: no node answered CLUSTER SLOTS ({'; '.join(errors)})")
