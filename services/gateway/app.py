"""Composition of the embedded guard: every core in one process, wired from its settings."""

from __future__ import annotations

import logging
from functools import partial

from prometheus_client import CollectorRegistry

from services.core.errors import NotReady
from services.core.server import serve_rest_and_grpc
from services.core.settings import ServerSettings
from services.gateway.core import GatewayCore
from services.gateway.grpc_service import create_grpc_server
from services.gateway.metrics import GatewayMetrics
from services.gateway.rest import create_app
from services.gateway.settings import GatewaySettings
from services.logic.core import LogicCore
from services.logic.metrics import LogicMetrics
from services.logic.settings import LogicSettings
from services.perception import PerceptionCore, PerceptionSettings
from services.revision.core import RevisionCore
from services.revision.settings import RevisionSettings

log = logging.getLogger("guardad")


async def build_embedded(
    gateway: GatewaySettings | None = None,
    logic: LogicSettings | None = None,
    revision: RevisionSettings | None = None,
    perception: PerceptionSettings | None = None,
) -> GatewayCore:
    """The gateway with the logic, revision and (when enabled) perception cores in process, sharing one
    metrics registry. Raises NotReady when perception is enabled but its model cannot be loaded."""
    gateway = gateway or GatewaySettings()
    registry = CollectorRegistry()
    logic_core = LogicCore.from_settings(logic or LogicSettings(), metrics=LogicMetrics(registry))
    perception_core: PerceptionCore | None = None
    if gateway.perception:
        perception_core = PerceptionCore(perception or PerceptionSettings())
        try:
            await perception_core.start()
        except NotReady as exc:
            await perception_core.close()
            raise NotReady(
                f"{exc.message} (run `make models`, or set GUARDAD_GATEWAY_PERCEPTION=false to serve steps "
                "with detections only)"
            ) from exc
    return GatewayCore(
        logic_core,
        revision=RevisionCore.from_settings(revision or RevisionSettings()),
        perception=perception_core,
        settings=gateway,
        metrics=GatewayMetrics(registry),
    )


async def serve(server: ServerSettings) -> None:
    """The embedded guard: REST on ``server.port`` and gRPC on ``server.grpc_port`` until stopped."""
    core = await build_embedded()
    await serve_rest_and_grpc(
        "gateway", server, create_app(server, core), partial(create_grpc_server, core), core.close
    )
