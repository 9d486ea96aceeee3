"""Several server processes on the same ports (``GUARDAD_WORKERS``), so one host uses all its cores.

Each worker is a whole server (REST and gRPC on one event loop, its own core) that binds the ports with
SO_REUSEPORT; the kernel spreads incoming connections over the workers. The parent only supervises: it
forwards SIGTERM/SIGINT (and SIGHUP, the rules' reload) and, if a worker dies on its own, stops the others and exits non-zero, so the process
manager (systemd, Kubernetes) restarts the whole server rather than running it short-handed.

Workers share nothing in memory: state that must be shared (session windows, the inspector's history) has to
live in Redis, and per-process limits (the rate limiter) are per worker. Metrics are written to one directory
(Prometheus multiprocess mode, :mod:`services.core.metrics`), so a scrape of any worker reports all of them.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable, Coroutine
from multiprocessing.process import BaseProcess
from types import FrameType
from typing import Any

from services.core.errors import InvalidInput
from services.core.metrics import multiprocess_directory
from services.core.settings import ServerSettings

Serve = Callable[[ServerSettings], Coroutine[Any, Any, None]]

_STOP_GRACE_S = 15.0  # how long stopping workers may take before they are killed
_POLL_S = 0.2
_WORKER = "guardad-worker-"  # the workers' process names


def check_workers(server: ServerSettings, shared_state: bool, what: str = "") -> None:
    """Refuse a multi-worker setup that cannot work: ephemeral ports (each worker would get its own) or
    per-process state (``shared_state`` False: e.g. the in-memory session store)."""
    if server.workers == 1:
        return
    if server.port == 0 or server.grpc_port == 0:
        raise InvalidInput("GUARDAD_WORKERS > 1 needs fixed ports (GUARDAD_PORT and GUARDAD_GRPC_PORT not 0)")
    if not shared_state:
        raise InvalidInput(
            f"GUARDAD_WORKERS > 1 needs state shared between processes{what}: each worker has its own memory"
        )


def run_workers(server: ServerSettings, serve: Serve, *, log_level: str | None = None) -> int:
    """Run ``serve(server)``: in this process for one worker, else in ``server.workers`` child processes.

    ``serve`` must be a module-level coroutine function (children are spawned and import it by name).
    Returns the exit status."""
    if server.workers == 1:
        asyncio.run(serve(server))
        return 0
    context = multiprocessing.get_context("spawn")  # no inherited event loops, threads or sockets
    children: list[BaseProcess] = [
        context.Process(target=_worker, args=(serve, server, log_level), name=f"{_WORKER}{i}")
        for i in range(server.workers)
    ]
    stopping = False

    def stop(signum: int, frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True

    def forward(signum: int, frame: FrameType | None) -> None:
        for child in children:  # SIGHUP (reload the rules) is every worker's
            if child.is_alive() and child.pid is not None:
                os.kill(child.pid, signum)

    previous = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    previous[signal.SIGHUP] = signal.signal(signal.SIGHUP, forward)
    try:
        with multiprocess_directory(server.metrics_dir):  # the children inherit it: one scrape sees all
            for child in children:
                child.start()
            print(
                f"guardad: {len(children)} workers on ports {server.port}/{server.grpc_port}", file=sys.stderr
            )
            while not stopping and all(c.is_alive() for c in children):
                time.sleep(_POLL_S)
            failed = not stopping
            if failed:
                dead = [c for c in children if not c.is_alive()]
                print(
                    f"guardad: worker {dead[0].name} exited with status {dead[0].exitcode}; stopping the others",
                    file=sys.stderr,
                )
            _stop(children)
            return 1 if failed else 0
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def reload_every_worker() -> bool:
    """Ask the supervisor to pass SIGHUP (the rules' reload) to every worker, this one included; False when this
    process is not a worker of :func:`run_workers` (a single-process server: nothing else to tell)."""
    parent = multiprocessing.parent_process()
    if parent is None or parent.pid is None or not multiprocessing.current_process().name.startswith(_WORKER):
        return False
    os.kill(parent.pid, signal.SIGHUP)
    return True


def _stop(children: list[BaseProcess]) -> None:
    for child in children:
        if child.is_alive() and child.pid is not None:
            os.kill(child.pid, signal.SIGTERM)
    deadline = time.monotonic() + _STOP_GRACE_S
    for child in children:
        child.join(max(0.0, deadline - time.monotonic()))
        if child.is_alive():
            child.kill()
            child.join()


def _worker(serve: Serve, server: ServerSettings, log_level: str | None) -> None:
    from services.core.logs import configure_logging

    configure_logging(log_level)
    try:
        asyncio.run(serve(server))
    except KeyboardInterrupt:
        pass
