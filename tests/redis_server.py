"""Real Redis for tests: the machine's one, or a throwaway ``redis-server`` started (and installed) on demand.

- :func:`ensure_redis_url`: ``$GUARDAD_TEST_REDIS_URL`` if set, else 127.0.0.1:6379 if it answers PING, else a
  throwaway server started once for the test process and stopped at exit.
- :class:`RedisServer`: a private server on a free port, for tests that kill, pause or restart Redis (never
  do that to the shared one).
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
from types import TracebackType
from typing import Self

from redis.asyncio import Redis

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
    """A throwaway ``redis-server`` without persistence on a free port (or a given one, for restarts)."""

    def __init__(self, port: int | None = None) -> None:
        self.port = port if port is not None else free_port()
        self._binary = redis_server_binary()
        self._dir = tempfile.TemporaryDirectory(prefix="guardad-redis-")
        self._proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"redis://{HOST}:{self.port}/0"

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self, timeout_s: float = 10.0) -> None:
        """Start the server and wait until it answers PING."""
        if self.running:
            return
        self._proc = subprocess.Popen(
            [self._binary, "--port", str(self.port), "--bind", HOST, "--save", "", "--appendonly", "no",
             "--dir", self._dir.name, "--daemonize", "no", "--protected-mode", "no"],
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
