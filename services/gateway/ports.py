"""What the gateway needs of each part. In-process cores and remote clients both satisfy these."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from services.core.domain import Decision, RuleSetInfo, RulesReloaded, Step
from services.core.errors import InvalidInput
from services.logic.core import LogicResult
from services.revision.core import RevisionRequest, RevisionResult

if TYPE_CHECKING:  # perception's modules load only where it is configured (services.gateway.app)
    from services.perception import PerceptionCore, PerceptionResult


class LogicPort(Protocol):
    async def update(self, tenant: str, step: Step, *, order: int | None = None) -> LogicResult: ...

    async def commit(self, tenant: str, session_id: str, seq: int, decision: Decision) -> None: ...

    async def resubmit(self, tenant: str, step: Step) -> LogicResult: ...

    async def reset(self, tenant: str, session_id: str) -> bool: ...

    async def rules(self, tenant: str | None = None) -> RuleSetInfo: ...

    async def reload_rules(self) -> RulesReloaded: ...

    async def ready(self) -> bool: ...

    async def dependencies(self) -> dict[str, bool]: ...

    async def close(self) -> None: ...


class RevisionPort(Protocol):
    async def revise(self, request: RevisionRequest) -> RevisionResult: ...

    async def ready(self) -> bool: ...

    async def dependencies(self) -> dict[str, bool]: ...

    async def close(self) -> None: ...


class PerceptionPort(Protocol):
    async def detect(self, image_bytes: bytes) -> PerceptionResult: ...

    async def ready(self) -> bool: ...

    async def dependencies(self) -> dict[str, bool]: ...

    async def close(self) -> None: ...


class LocalPerception:
    """The in-process perception core behind the port (its readiness is a property, not a call)."""

    def __init__(self, core: PerceptionCore) -> None:
        self.core = core

    async def detect(self, image_bytes: bytes) -> PerceptionResult:
        return await self.core.detect(image_bytes)

    async def ready(self) -> bool:
        return self.core.ready

    async def dependencies(self) -> dict[str, bool]:
        return {}

    async def close(self) -> None:
        await self.core.close()


class UnavailablePerception:
    """In-process perception that cannot run here (its optional dependencies are not installed): every frame
    is answered InvalidInput (400) with ``reason``, which names what to install. It does not hold readiness
    back: the gateway serves steps that bring their detections."""

    def __init__(self, reason: str) -> None:
        self.reason = reason

    async def detect(self, image_bytes: bytes) -> PerceptionResult:
        raise InvalidInput(self.reason)

    async def ready(self) -> bool:
        return True

    async def dependencies(self) -> dict[str, bool]:
        return {}

    async def close(self) -> None:
        return None
