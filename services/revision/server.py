"""Run the revision service alone (``guardad serve revision`` or ``python -m services.revision``)."""

from __future__ import annotations

from functools import partial

from services.core.server import serve_rest_and_grpc
from services.core.service_auth import service_token
from services.core.settings import ServerSettings
from services.revision.core import RevisionCore
from services.revision.grpc_service import create_grpc_server
from services.revision.rest import create_app
from services.revision.settings import RevisionSettings


async def serve(server: ServerSettings) -> None:
    core = RevisionCore.from_settings(RevisionSettings())
    await serve_rest_and_grpc(
        "revision",
        server,
        create_app(server, core),
        partial(create_grpc_server, core, service_token=service_token(server)),
        core.close,
    )
