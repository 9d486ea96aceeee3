"""The client tests reuse the gateway fixtures: a real uvicorn serving a gateway."""

from tests.gateway.conftest import live_server

__all__ = ["live_server"]
