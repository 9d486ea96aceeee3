"""Run the logic-state service alone (``guardad serve logic``)."""

from __future__ import annotations

from functools import partial

from services.core.server import serve_rest_and_grpc
from services.core.service_auth import service_token
from services.core.settings import ServerSettings
from services.logic.core import LogicCore
from services.logic.grpc_service import create_grpc_server
from services.logic.rest import create_app
from services.logic.settings import LogicSettings


async def serve(server: ServerSettings) -> None:
    core = LogicCore.from_settings(LogicSettings())
    await serve_rest_and_grpc(
        "logic",
        server,
        create_app(server, core),
        partial(create_grpc_server, core, service_token=service_token(server)),
        core.close,
        reload=core.reload_rules,
    )
