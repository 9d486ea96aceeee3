"""Settings shared by every server: where to listen."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class ServerSettings(BaseSettings):
    """Network settings of a GuardAD server process. Environment prefix ``GUARDAD_``."""

    model_config = SettingsConfigDict(
        env_prefix="GUARDAD_", extra="ignore", frozen=True, use_attribute_docstrings=True
    )

    host: str = "127.0.0.1"
    """Interface the HTTP server binds to."""

    port: int = Field(default=8080, ge=0, le=65535)
    """HTTP port (0 picks a free one)."""

    grpc_port: int = Field(default=50051, ge=0, le=65535)
    """gRPC port of the service (0 picks a free one)."""

    workers: int = Field(default=1, ge=1, le=64)
    """Server processes sharing the ports (SO_REUSEPORT: the kernel spreads connections over them), to use
    several cores on one host. More than 1 needs fixed ports and shared state (the Redis session store);
    metrics and rate limits are then per worker. With Kubernetes prefer 1 and more replicas."""

    max_body_bytes: int = Field(default=8 * 1024 * 1024, ge=1024)
    """Largest request body accepted, in bytes (larger ones get 413 before they are parsed)."""
