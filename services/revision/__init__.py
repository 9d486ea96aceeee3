"""The revision service: prompt generators G(Zhat_t), model adapters, strategies, deadline and fallback.

The public API is :class:`RevisionCore` with :class:`RevisionRequest` / :class:`RevisionResult`; transports
live in :mod:`services.revision.rest` and :mod:`services.revision.grpc_service`, and
:class:`services.revision.client.GrpcRevisionClient` is the same interface over the network.
"""

from services.revision.core import RevisionCore, RevisionRequest, RevisionResult
from services.revision.settings import RevisionSettings

__all__ = ["RevisionCore", "RevisionRequest", "RevisionResult", "RevisionSettings"]
