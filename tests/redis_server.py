"""Real Redis for tests: the machine's one, or a throwaway ``redis-server`` started (and installed) on demand.

- :func:`ensure_redis_url`: ``$GUARDAD_TEST_REDIS_URL`` if set, else 127.0.0.1:6379 if it answers PING, else a
  throwaway server started once for the test process and stopped at exit.
- :class:`RedisServer`: a private server on a free port, for tests that kill, pause or restart Redis (never
  do that to the shared one).
- :class:`RedisClusterServers`: a local Redis Cluster (3 masters + 3 replicas) on free ports.
- :class:`RedisSentinelServers`: a master, 2 replicas and 3 sentinels watching them, on free ports.
- :func:`unique_prefix`, :func:`delete_prefixed`: a test's own keys on a shared Redis, and their cleanup.
"""

from __future__ import annotations

import atexit
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import uuid
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any, Self

import redis
from redis.asyncio import Redis

from services.logic.store.topology import RedisTopology

HOST = "127.0.0.1"
DEFAULT_PORT = 6379
URL_ENV = "GUARDAD_TEST_REDIS_URL"

_session_server: RedisServer | None = None


def ping(port: int, host: str = HOST, timeout_s: float = 0.2) -> bool:
    """Whether a Redis answers PING at ``host:port`` (raw RESP, so no client or event loop is needed)."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            sock.sendall(b"PING\r\n")
            return sock.recv(64).startswith(b"+PONG")
    except OSError:
        return False


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind((HOST, 0))
        port: int = sock.getsockname()[1]
        return port


def free_cluster_port() -> int:
    """A free port whose Cluster bus port (port + 10000) is free too."""
    while True:
        port = free_port()
        if port + 10000 > 65535:
            continue
        with socket.socket() as sock:
            try:
                sock.bind((HOST, port + 10000))
            except OSError:
                continue
        return port


def redis_server_binary() -> str:
    """Path of ``redis-server``, installing it with apt-get when missing (fresh CI machines)."""
    found = shutil.which("redis-server")
    if found:
        return found
    apt = shutil.which("apt-get")
    if apt is None:
        raise RuntimeError(
            f"redis-server is not installed and apt-get is unavailable; install it or set {URL_ENV}"
        )
    sudo: list[str] = [] if os.geteuid() == 0 else ["sudo", "-n"]
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    install = [*sudo, apt, "install", "-y", "-q", "redis-server"]
    if subprocess.run(install, env=env, capture_output=True, timeout=600).returncode != 0:
        # The package lists may be missing or stale on a fresh image.
        subprocess.run([*sudo, apt, "update", "-q"], env=env, capture_output=True, timeout=600)
        result = subprocess.run(install, env=env, capture_output=True, text=True, timeout=600)
        if result.returncode != 0:
            raise RuntimeError(f"could not install redis-server: {result.stderr.strip()[-2000:]}")
    found = shutil.which("redis-server")
    if not found:
        raise RuntimeError("redis-server was installed but is not on PATH")
    return found


class RedisServer:
    """A throwaway ``redis-server`` without persistence on a free port (or a given one, for restarts).

    ``args`` are added to the command line; ``config``, when given, is written to a file in the server's own
    directory and passed first (a sentinel needs a config file it can rewrite)."""

    def __init__(
        self, port: int | None = None, *, args: Sequence[str] = (), config: str | None = None
    ) -> None:
        self.port = port if port is not None else free_port()
        self._binary = redis_server_binary()
        self._dir = tempfile.TemporaryDirectory(prefix="guardad-redis-")
        self._proc: subprocess.Popen[bytes] | None = None
        self._args = list(args)
        self._config: list[str] = []
        if config is not None:
            path = os.path.join(self._dir.name, "redis.conf")
            with open(path, "w") as f:
                f.write(config)
            self._config = [path]

    @property
    def dir(self) -> str:
        return self._dir.name

    @property
    def url(self) -> str:
        return f"redis://{HOST}:{self.port}/0"

    @property
    def pid(self) -> int:
        """The server process's id (to pin it to cores, say)."""
        if self._proc is None:
            raise RuntimeError("the server is not running")
        return self._proc.pid

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self, timeout_s: float = 10.0) -> None:
        """Start the server and wait until it answers PING."""
        if self.running:
            return
        self._proc = subprocess.Popen(
            [self._binary, *self._config, "--port", str(self.port), "--bind", HOST, "--save", "",
             "--appendonly", "no", "--dir", self._dir.name, "--daemonize", "no", "--protected-mode", "no",
             *self._args],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )  # fmt: skip
        deadline = time.monotonic() + timeout_s
        while not ping(self.port):
            if self._proc.poll() is not None:
                self._proc = None
                raise RuntimeError(f"redis-server exited at start (is port {self.port} taken?)")
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"redis-server on port {self.port} did not answer PING in {timeout_s} s")
            time.sleep(0.01)

    def kill(self) -> None:
        """SIGKILL: the server dies without closing anything, as in a crash."""
        if self._proc is not None:
            self._proc.kill()
            self._proc.wait()
            self._proc = None

    def stop(self) -> None:
        """Terminate (SIGCONT first, in case it is paused) and reap the process."""
        if self._proc is None:
            return
        if self._proc.poll() is None:
            self._proc.send_signal(signal.SIGCONT)
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._proc = None

    def pause(self) -> None:
        """SIGSTOP: connections open (the kernel accepts them) but nothing answers, as in a hung server."""
        assert self._proc is not None
        self._proc.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        assert self._proc is not None
        self._proc.send_signal(signal.SIGCONT)

    def close(self) -> None:
        self.stop()
        self._dir.cleanup()

    def __enter__(self) -> Self:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


# Topologies are started once per test session on a busy machine: waits are generous, and each start retries
# on fresh ports (a free port can be taken between picking it and binding it).
TOPOLOGY_TIMEOUT_S = 30.0
_START_TRIES = 3


def wait_for(what: str, ready: Callable[[], bool], timeout_s: float = TOPOLOGY_TIMEOUT_S) -> None:
    """Poll ``ready`` until it holds; RuntimeError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if ready():
                return
        except (redis.RedisError, OSError):
            pass  # not up yet
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} within {timeout_s:.0f} s")
        time.sleep(0.1)


def sync_client(port: int, **kwargs: Any) -> redis.Redis:
    """A blocking client for setting up and probing a topology (no event loop needed)."""
    return redis.Redis(host=HOST, port=port, socket_timeout=5.0, socket_connect_timeout=5.0, **kwargs)


class _Servers:
    """Processes started together and stopped together (also when starting fails half way)."""

    def __init__(self) -> None:
        self.servers: list[RedisServer] = []

    def _start(self, make: Callable[[], RedisServer]) -> RedisServer:
        for attempt in range(_START_TRIES):
            server = make()
            try:
                server.start(timeout_s=TOPOLOGY_TIMEOUT_S)
            except RuntimeError:
                server.close()
                if attempt == _START_TRIES - 1:
                    raise
                continue
            self.servers.append(server)
            return server
        raise AssertionError("unreachable")

    def close(self) -> None:
        for server in reversed(self.servers):
            server.close()
        self.servers.clear()

    def __enter__(self) -> Self:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def start(self) -> None:
        raise NotImplementedError


class RedisClusterServers(_Servers):
    """A Redis Cluster of 3 masters with ``replicas`` replicas each (default 1; ``redis-cli --cluster create``)
    on free loopback ports."""

    MASTERS = 3

    def __init__(self, *, node_timeout_ms: int = 5000, replicas: int = 1) -> None:
        super().__init__()
        self.node_timeout_ms = node_timeout_ms  # how long a node is unreachable before its replica takes over
        self.replicas = replicas

    def server(self, port: int) -> RedisServer:
        """The node listening on ``port``."""
        return next(s for s in self.servers if s.port == port)

    def replica_of(self, port: int) -> int:
        """The port of a replica of the master on ``port``."""
        return self.replicas_of(port)[0]

    def replicas_of(self, port: int) -> list[int]:
        """The ports of the replicas of the master on ``port``."""
        found = []
        for other in self.ports:
            if other != port:
                with sync_client(other) as client:
                    role = client.execute_command("ROLE")
                if role[0] == b"slave" and int(role[2]) == port:
                    found.append(other)
        if not found:
            raise RuntimeError(f"the master on port {port} has no replica")
        return found

    @property
    def nodes(self) -> list[str]:
        """Every node as ``host:port`` (the seed list the store's settings take)."""
        return [f"{HOST}:{s.port}" for s in self.servers]

    @property
    def ports(self) -> list[int]:
        return [s.port for s in self.servers]

    def primaries(self) -> list[int]:
        """The ports of the nodes that are masters now."""
        ports = []
        for port in self.ports:
            with sync_client(port) as client:
                if client.execute_command("ROLE")[0] == b"master":
                    ports.append(port)
        return ports

    @property
    def topology(self) -> RedisTopology:
        return RedisTopology(mode="cluster", cluster_nodes=tuple(self.nodes))

    def delete_prefixed(self, prefix: str) -> None:
        """Delete every key under ``prefix``, on every master."""
        for port in self.primaries():
            with sync_client(port) as client:
                for key in list(client.scan_iter(match=f"{prefix}*", count=1000)):
                    client.delete(key)

    def start(self) -> None:
        args = ["--cluster-enabled", "yes", "--cluster-config-file", "nodes.conf",
                "--cluster-node-timeout", str(self.node_timeout_ms)]  # fmt: skip
        for _ in range(self.MASTERS * (1 + self.replicas)):
            self._start(lambda: RedisServer(free_cluster_port(), args=args))
        cli = shutil.which("redis-cli")
        if cli is None:
            raise RuntimeError("redis-cli is missing (it ships with redis-server)")
        result = subprocess.run(
            [
                cli,
                "--cluster",
                "create",
                *self.nodes,
                "--cluster-replicas",
                str(self.replicas),
                "--cluster-yes",
            ],
            capture_output=True,
            text=True,
            timeout=TOPOLOGY_TIMEOUT_S * 2,
        )
        if result.returncode != 0:
            raise RuntimeError(f"redis-cli --cluster create failed: {result.stdout[-2000:]}{result.stderr}")
        # create returns once the slots are assigned; every node must also agree the cluster is ok and know all
        # the others before a client's CLUSTER SLOTS is trustworthy.
        for port in self.ports:
            wait_for(f"cluster node {port} reports cluster_state ok", lambda port=port: self._node_ok(port))
        # And every replica in sync with its master (else a WAIT for it times out).
        for port in self.ports:
            wait_for(f"cluster node {port} in sync with its master", lambda port=port: self._synced(port))

    def _synced(self, port: int) -> bool:
        with sync_client(port) as client:
            info = client.info("replication")
        return info["role"] == "master" or info.get("master_link_status") == "up"

    def _node_ok(self, port: int) -> bool:
        with sync_client(port) as client:
            info = client.cluster("INFO")
        return bool(
            info["cluster_state"] == "ok"
            and int(info["cluster_known_nodes"]) == len(self.servers)
            and int(info["cluster_slots_ok"]) == 16384
        )


class RedisSentinelServers(_Servers):
    """A master with 2 replicas and 3 sentinels monitoring it as :attr:`SERVICE` (quorum 2)."""

    SERVICE = "guardad-test"
    REPLICAS = 2
    SENTINELS = 3

    def __init__(self, *, down_after_ms: int = 5000) -> None:
        super().__init__()
        self.down_after_ms = down_after_ms  # how long the master is unreachable before the sentinels act

    @property
    def replicas(self) -> list[RedisServer]:
        return self.servers[1 : 1 + self.REPLICAS]

    @property
    def master(self) -> RedisServer:
        return self.servers[0]

    @property
    def sentinels(self) -> list[str]:
        """The sentinels as ``host:port``."""
        return [f"{HOST}:{s.port}" for s in self.servers[1 + self.REPLICAS :]]

    @property
    def topology(self) -> RedisTopology:
        return RedisTopology(mode="sentinel", sentinels=tuple(self.sentinels), sentinel_service=self.SERVICE)

    def start(self) -> None:
        master = self._start(RedisServer)
        for _ in range(self.REPLICAS):
            self._start(lambda: RedisServer(args=["--replicaof", HOST, str(master.port)]))
        # Replicas first: a sentinel learns them from the master's INFO when it connects, and only every 10 s
        # after that.
        wait_for("both replicas in sync with the master", lambda: self._replicas_synced(master.port))
        config = (
            f"sentinel monitor {self.SERVICE} {HOST} {master.port} 2\n"
            f"sentinel down-after-milliseconds {self.SERVICE} {self.down_after_ms}\n"
            f"sentinel failover-timeout {self.SERVICE} 10000\n"
        )
        for _ in range(self.SENTINELS):
            self._start(lambda: RedisServer(config=config, args=["--sentinel"]))
        for address in self.sentinels:
            port = int(address.rsplit(":", 1)[1])
            wait_for(f"sentinel {port} sees the master and both replicas", lambda port=port: self._sees(port))

    def _replicas_synced(self, port: int) -> bool:
        with sync_client(port) as client:
            info = client.info("replication")
        online = [v for k, v in info.items() if k.startswith("slave") and isinstance(v, dict)]
        return len(online) == self.REPLICAS and all(v.get("state") == "online" for v in online)

    def _sees(self, port: int) -> bool:
        with sync_client(port, decode_responses=True) as client:
            master = client.execute_command("SENTINEL", "MASTER", self.SERVICE)
        fields = dict(zip(master[::2], master[1::2], strict=True)) if isinstance(master, list) else master
        return bool(
            int(fields["num-slaves"]) == self.REPLICAS
            and "s_down" not in fields["flags"]
            and int(fields["port"]) == self.master.port
        )


def ensure_redis_url() -> str:
    """A Redis URL for tests; starts a throwaway server (once per process) when no Redis is reachable."""
    global _session_server
    if url := os.environ.get(URL_ENV):
        return url
    if ping(DEFAULT_PORT):
        return f"redis://{HOST}:{DEFAULT_PORT}/0"
    if _session_server is None:
        server = RedisServer()
        server.start()
        atexit.register(server.close)
        _session_server = server
    return _session_server.url


def unique_prefix() -> str:
    return f"guardad-test-{uuid.uuid4().hex}:"


async def delete_prefixed(url: str, prefix: str) -> None:
    """Delete every key under ``prefix``."""
    client = Redis.from_url(url)
    try:
        keys = [key async for key in client.scan_iter(match=f"{prefix}*", count=1000)]
        if keys:
            await client.delete(*keys)
    finally:
        await client.aclose()
