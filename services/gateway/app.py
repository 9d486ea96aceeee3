"""Composition of the gateway: each part in process (embedded, the default) or a remote gRPC client."""

from __future__ import annotations

import logging
from functools import partial
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry

from services.core.errors import NotReady
from services.core.metrics import set_build_info
from services.core.server import serve_rest_and_grpc
from services.core.service_auth import read_token
from services.core.settings import ServerSettings
from services.core.version import SERVER_VERSION
from services.gateway.core import GatewayCore
from services.gateway.grpc_service import create_grpc_server
from services.gateway.inspector import Inspector
from services.gateway.metrics import GatewayMetrics
from services.gateway.ports import (
    LocalPerception,
    LogicPort,
    PerceptionPort,
    RevisionPort,
    UnavailablePerception,
)
from services.gateway.rest import create_app
from services.gateway.settings import GatewaySettings
from services.logic.client import GrpcLogicClient
from services.logic.core import LogicCore
from services.logic.metrics import LogicMetrics
from services.logic.settings import LogicSettings
from services.revision.client import GrpcRevisionClient
from services.revision.core import RevisionCore
from services.revision.settings import RevisionSettings

if TYPE_CHECKING:
    from services.perception import PerceptionSettings

log = logging.getLogger("guardad")


async def build_gateway(
    gateway: GatewaySettings | None = None,
    logic: LogicSettings | None = None,
    revision: RevisionSettings | None = None,
    perception: PerceptionSettings | None = None,
) -> GatewayCore:
    """The gateway over its parts: each one in process, or remote where its ``*_target`` setting names a gRPC
    address. In-process cores share the gateway's metrics registry. Raises NotReady when in-process
    perception is enabled but its model cannot be loaded. Without the ``perception`` extra installed, in-process
    perception is left out (logged): steps with detections are decided, a frame is answered 400 naming the
    extra."""
    gateway = gateway or GatewaySettings()
    logic = logic or LogicSettings()
    revision = revision or RevisionSettings()
    registry = CollectorRegistry()
    timeout = gateway.remote_timeout_s
    tls = gateway.client_tls()
    token = read_token(gateway.service_token_file) if gateway.service_token_file is not None else None
    logic_port: LogicPort = (
        GrpcLogicClient(gateway.logic_target, timeout_s=timeout, tls=tls, service_token=token)
        if gateway.logic_target
        else LogicCore.from_settings(logic, metrics=LogicMetrics(registry))
    )
    revision_port: RevisionPort = (
        GrpcRevisionClient(gateway.revision_target, settings=revision, tls=tls, service_token=token)
        if gateway.revision_target
        else RevisionCore.from_settings(revision)
    )
    perception_port: PerceptionPort | None = None
    # Perception's modules are imported only here, when it is configured (in process, they need its extra).
    if gateway.perception_target:
        from services.perception.client import GrpcPerceptionClient

        perception_port = GrpcPerceptionClient(
            gateway.perception_target, timeout_s=timeout, tls=tls, service_token=token
        )
    elif gateway.perception and (missing := _missing_perception_extra()):
        reason = (
            "in-process perception needs the 'perception' extra (pip install 'guardad[perception]'; "
            f"not installed: {', '.join(missing)}): send the step's entities instead of a frame"
        )
        log.warning("%s; set GUARDAD_GATEWAY_PERCEPTION=false to serve detections only", reason)
        perception_port = UnavailablePerception(reason)
    elif gateway.perception:
        from services.perception import PerceptionCore, PerceptionSettings

        perception_core = PerceptionCore(perception or PerceptionSettings())
        try:
            await perception_core.start()
        except NotReady as exc:
            await perception_core.close()
            raise NotReady(
                f"{exc.message} (run `make models`, or set GUARDAD_GATEWAY_PERCEPTION=false to serve steps "
                "with detections only)"
            ) from exc
        perception_port = LocalPerception(perception_core)
    metrics = GatewayMetrics(registry)
    if gateway.logic_target:  # the rules live in the logic service: this process decides with none
        set_build_info(metrics.build_info, SERVER_VERSION, "")
    return GatewayCore(
        logic_port,
        revision=revision_port,
        perception=perception_port,
        settings=gateway,
        metrics=metrics,
        observations=logic.observations,
        # Recent decisions in Redis when the logic keeps its windows there (history_store 'auto').
        inspector=Inspector.from_settings(gateway, metrics, logic),
    )


def _missing_perception_extra() -> tuple[str, ...]:
    from services.perception import missing_extra

    return missing_extra()


def state_is_shared(gateway: GatewaySettings | None = None, logic: LogicSettings | None = None) -> bool:
    """Whether every worker process would see the same sessions: the windows in Redis (or in a remote logic
    service) and the inspector's history in Redis (or off)."""
    gateway = gateway or GatewaySettings()
    logic = logic or LogicSettings()
    windows_shared = bool(gateway.logic_target) or logic.store == "redis"
    history = gateway.history_store
    if history == "auto":
        history = "redis" if logic.store == "redis" else "memory"
    return windows_shared and history != "memory"


async def serve(server: ServerSettings) -> None:
    """The gateway: REST on ``server.port`` and gRPC on ``server.grpc_port`` until stopped."""
    core = await build_gateway()
    await serve_rest_and_grpc(
        "gateway",
        server,
        create_app(server, core),
        partial(create_grpc_server, core),
        core.close,
        reload=core.reload_rules if core.rules_here else _no_rules_here,
    )


async def _no_rules_here() -> None:
    """SIGHUP to a gateway in remote mode: it has no rule files to read (each of its workers would forward the
    reload otherwise, to whichever logic process each call reached)."""
    log.warning(
        "SIGHUP: the rules are the logic service's (GUARDAD_GATEWAY_LOGIC_TARGET), nothing reloaded here: "
        "POST /v1/rules:reload reloads the logic process it reaches, SIGHUP to a logic process reloads that one"
    )
