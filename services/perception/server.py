"""Run the perception service alone: one core behind REST (uvicorn) and gRPC, until SIGINT/SIGTERM."""

from __future__ import annotations

import sys

from services.core import tracing
from services.core.server import describe, rest_server, rest_sockets
from services.core.service_auth import service_token
from services.core.settings import ServerSettings
from services.core.tls import ServerTls

from .core import PerceptionCore
from .grpc_service import create_grpc_server
from .rest import create_app
from .settings import PerceptionSettings


async def serve(host: str, port: int, grpc_port: int) -> None:
    """Load the detector (``GUARDAD_PERCEPTION_*`` settings), then serve REST on ``host:port`` and gRPC on
    ``host:grpc_port`` until the process is told to stop; the other ``GUARDAD_*`` server settings (body limit)
    come from the environment.

    Raises NotReady when the model cannot be loaded (``make models`` has not run?), before binding any port.
    """
    server = ServerSettings.model_validate(
        {**ServerSettings().model_dump(), "host": host, "port": port, "grpc_port": grpc_port}
    )
    tls = ServerTls.from_settings(server)
    core = PerceptionCore(PerceptionSettings())
    tracing.configure(service="perception")
    try:
        await core.start()
        bare_ipv6 = ":" in server.host and not server.host.startswith("[")
        grpc_host = f"[{server.host}]" if bare_ipv6 else server.host
        grpc_server, bound = create_grpc_server(
            core,
            f"{grpc_host}:{server.grpc_port}",
            tls.grpc_credentials() if tls is not None else None,
            service_token=service_token(server),
        )
        await grpc_server.start()
        print(
            f"guardad perception: {core.detector.name}; gRPC{describe(tls)} on {grpc_host}:{bound}",
            file=sys.stderr,
            flush=True,
        )
        rest = rest_server(create_app(server, core), server, tls)
        try:
            await rest.serve(sockets=rest_sockets(server))
        finally:
            await grpc_server.stop(1.0)
    finally:
        await core.close()
        tracing.shutdown()


async def serve_settings(server: ServerSettings) -> None:
    """:func:`serve` on the host and ports of ``server`` (the form the worker runner calls)."""
    await serve(server.host, server.port, server.grpc_port)
