"""Running a service: its REST app (uvicorn) and its gRPC server side by side, until the process stops."""

from __future__ import annotations

import asyncio
import gc
import logging
import signal
import socket
import sys
from collections.abc import Awaitable, Callable

import grpc.aio
import uvicorn
from fastapi import FastAPI

from services.core import tracing
from services.core.errors import GuardError
from services.core.settings import ServerSettings
from services.core.tls import ServerTls

log = logging.getLogger("guardad")

#: Builds a service's gRPC server bound to an address, over TLS with the credentials (None: plaintext).
GrpcFactory = Callable[[str, grpc.ServerCredentials | None], tuple[grpc.aio.Server, int]]


async def serve_rest_and_grpc(
    name: str,
    server: ServerSettings,
    app: FastAPI,
    grpc_factory: GrpcFactory,
    close: Callable[[], Awaitable[None]],
    reload: Callable[[], Awaitable[object]] | None = None,
) -> None:
    """Serve ``app`` on ``server.port`` and the gRPC server on ``server.grpc_port`` (both over TLS when
    ``GUARDAD_TLS_CERT_FILE`` is set); ``close`` the core after. With ``reload``, SIGHUP runs it (the rules'
    reload: its outcome is logged, the server keeps serving). Tracing is set up from ``GUARDAD_TRACING_*`` (see
    :mod:`services.core.tracing`)."""
    if reload is not None:
        on_sighup(reload)
    configure_gc(server)  # the core and the app are built by now
    tracing.configure(service=name)
    try:
        tls = ServerTls.from_settings(server)
        grpc_server, grpc_port = grpc_factory(
            f"{server.host}:{server.grpc_port}", tls.grpc_credentials() if tls is not None else None
        )
        await grpc_server.start()
        print(
            f"guardad {name}: gRPC{describe(tls)} on {server.host}:{grpc_port}", file=sys.stderr, flush=True
        )
        rest = rest_server(app, server, tls)
        try:
            await rest.serve(sockets=rest_sockets(server))
        finally:
            await grpc_server.stop(1.0)
    finally:
        await close()
        tracing.shutdown()


def configure_gc(server: ServerSettings) -> None:
    """Set the garbage collector up for serving, once the service's core and app are built: what exists by
    now (modules, rules, models, routes: 100k+ objects) lives as long as the process, so it is frozen out of the
    collector's full passes, each of which would walk it again inside whichever request triggered it (about
    1 ms per decision on average, bench/budget.py); and the young generation's threshold is ``server``'s (the
    older generations' stay)."""
    gc.freeze()
    _, middle, old = gc.get_threshold()
    gc.set_threshold(server.gc_young_threshold, middle, old)


def rest_server(app: FastAPI, server: ServerSettings, tls: ServerTls | None) -> uvicorn.Server:
    """The uvicorn server of ``app`` on ``server.host:server.port``, serving HTTPS with ``tls``."""
    config = uvicorn.Config(
        app,
        host=server.host,
        port=server.port,
        log_level="info",
        access_log=server.access_log,
        timeout_keep_alive=server.keep_alive_s,
    )
    if tls is not None:
        config.load()
        config.ssl = tls.rest_context()  # ours: it follows the files as they are reloaded
    return uvicorn.Server(config)


def describe(tls: ServerTls | None) -> str:
    """How a server's port is secured, for its start-up line."""
    return "" if tls is None else " (mutual TLS)" if tls.mutual else " (TLS)"


def on_sighup(reload: Callable[[], Awaitable[object]]) -> None:
    """Run ``reload`` on each SIGHUP (one at a time: a signal during a reload starts another after it)."""
    loop = asyncio.get_running_loop()
    lock = asyncio.Lock()
    running: set[asyncio.Task[None]] = set()  # kept referenced until done

    async def run() -> None:
        async with lock:
            try:
                await reload()
            except GuardError as exc:  # an invalid rule file: logged by the reload, the old rules stay
                log.warning("SIGHUP: not reloaded: %s", exc.message)
            except Exception:
                log.exception("SIGHUP: reload failed")

    def signalled() -> None:
        task = loop.create_task(run())
        running.add(task)
        task.add_done_callback(running.discard)

    loop.add_signal_handler(signal.SIGHUP, signalled)


def rest_sockets(server: ServerSettings) -> list[socket.socket] | None:
    """The HTTP listening socket, bound with SO_REUSEPORT when several workers share the port (gRPC servers
    set it by default on Linux); None for one worker (uvicorn binds as usual)."""
    if server.workers == 1:
        return None
    family = socket.AF_INET6 if ":" in server.host else socket.AF_INET
    # proto=IPPROTO_TCP matters: asyncio sets TCP_NODELAY only on sockets that say they are TCP, and without
    # it a response's header and body writes wait out the client's delayed ACK (40 ms per request).
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.bind((server.host.strip("[]"), server.port))
    sock.set_inheritable(True)
    return [sock]
