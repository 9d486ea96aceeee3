"""Settings of the gateway (the public API). Environment prefix ``GUARDAD_GATEWAY_``."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class GatewaySettings(BaseSettings):
    """Auth, limits and per-request defaults of the public API."""

    model_config = SettingsConfigDict(
        env_prefix="GUARDAD_GATEWAY_", extra="ignore", frozen=True, use_attribute_docstrings=True
    )

    logic_target: str = ""
    """gRPC address (host:port) of a remote logic-state service; empty runs it in process."""

    perception_target: str = ""
    """gRPC address of a remote perception service; empty runs it in process (when ``perception`` is on)."""

    revision_target: str = ""
    """gRPC address of a remote revision service; empty runs it in process."""

    remote_timeout_s: float = Field(default=1.0, gt=0.0)
    """Bound on each call to a remote logic or perception service (revision is bounded by its deadline)."""

    perception: bool = True
    """Run perception in process for steps that bring a frame and no detections (needs `make models`)."""

    auth_disabled: bool = False
    """Switch API-key auth off (local use only): every request then acts as tenant 'default'."""

    api_keys: str = ""
    """API keys and their tenants, 'key1=tenant1,key2=tenant2' (use a keys file for many keys)."""

    api_keys_file: Path | None = None
    """File of API keys, one 'key tenant' pair per line ('#' comments); read at start."""

    max_batch_steps: int = Field(default=256, ge=1)
    """Most steps in one check:batch call (413 beyond)."""

    rate_limit_rps: float = Field(default=0.0, ge=0.0)
    """Sustained requests per second allowed per tenant (0 = no limit); a batch counts once per step."""

    rate_limit_burst: int = Field(default=200, ge=1)
    """Requests a tenant may send at once above its sustained rate."""

    max_frame_b64_bytes: int = Field(default=12 * 1024 * 1024, ge=1)
    """Largest base64 frame string accepted, checked before decoding (413 beyond)."""
