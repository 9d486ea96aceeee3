"""Settings of the gateway (the public API). Environment prefix ``GUARDAD_GATEWAY_``."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from services.core.tls import ClientTls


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

    tls_ca_file: Path | None = None
    """PEM CA bundle the remote logic, perception and revision services' certificates are verified against;
    set, the gateway calls them over TLS (their GUARDAD_TLS_CERT_FILE). Unset: plaintext."""

    tls_cert_file: Path | None = None
    """PEM client certificate the gateway presents to the remote services (mutual TLS: their
    GUARDAD_TLS_CLIENT_CA_FILE); needs ``tls_ca_file`` and ``tls_key_file``."""

    tls_key_file: Path | None = None
    """PEM private key of ``tls_cert_file``."""

    tls_reload_check_s: float = Field(default=5.0, ge=0.0)
    """How often, at most, a call to a remote service checks whether the CA, certificate or key files changed
    (0: at every call); a changed set that loads is used for new calls without a restart, one that does not is
    logged and the old one stays."""

    service_token_file: Path | None = None
    """File holding the service token the remote logic, perception and revision services require (their
    GUARDAD_SERVICE_TOKEN_FILE), sent with every call to them."""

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

    admin_api_keys: str = ""
    """Admin keys, comma-separated, for the admin endpoints (POST /v1/rules:reload): none of them may be a
    tenant's key, and tenant keys are refused there. Empty: no admin access (403), unless auth is disabled."""

    max_batch_steps: int = Field(default=256, ge=1)
    """Most steps in one check:batch call (413 beyond)."""

    rate_limit_rps: float = Field(default=0.0, ge=0.0)
    """Sustained requests per second allowed per tenant (0 = no limit); a batch counts once per step."""

    rate_limit_burst: int = Field(default=200, ge=1)
    """Requests a tenant may send at once above its sustained rate."""

    max_frame_b64_bytes: int = Field(default=12 * 1024 * 1024, ge=1)
    """Largest base64 frame string accepted, checked before decoding (413 beyond)."""

    history_store: Literal["auto", "memory", "redis", "off"] = "auto"
    """Where the decision inspector keeps recent decisions and frames: 'auto' (Redis when the logic's
    GUARDAD_LOGIC_STORE is redis, else memory), 'memory' (this process), 'redis' (shared by replicas; needed
    for the inspector to see every replica's decisions) or 'off' (no inspector)."""

    history_redis_url: str = ""
    """A standalone Redis of its own for the inspector's history; empty: the logic's Redis
    (GUARDAD_LOGIC_REDIS_URL, or the cluster or sentinels that GUARDAD_LOGIC_REDIS_MODE selects)."""

    history_redis_prefix: str = ""
    """Key prefix of the inspector's Redis keys; empty: the logic's GUARDAD_LOGIC_REDIS_PREFIX."""

    history_redis_timeout_s: float = Field(default=0.5, gt=0.0)
    """Bound on each inspector Redis call (recording runs in the background, off the check path)."""

    history_max_decisions: int = Field(default=200, ge=1, le=100_000)
    """Recent decisions kept per session (older ones are dropped)."""

    history_max_frames: int = Field(default=5, ge=1, le=1000)
    """Recent frames kept per session, each with its perception result (boxes, classes, regions, lights)."""

    history_max_frame_bytes: int = Field(default=2 * 1024 * 1024, ge=1)
    """Largest frame image kept; a larger one keeps only its overlay data."""

    history_max_sessions: int = Field(default=1000, ge=1)
    """Sessions per tenant in the inspector's index; the least recently active one beyond is forgotten."""

    history_ttl_s: float | None = Field(default=None, gt=0.0)
    """Idle time after which a session's history expires (refreshed by each decision); default: the
    logic's GUARDAD_LOGIC_SESSION_TTL_S, so the history expires with the session."""

    history_queue_size: int = Field(default=1024, ge=1)
    """Decisions waiting to be written to a Redis history; beyond, a decision is not recorded (counted in
    guardad_inspector_failures_total{reason="queue_full"}), the check is unaffected."""

    history_subscriber_queue: int = Field(default=64, ge=1)
    """Live events buffered per event-stream subscriber; a slow one loses the oldest and is told to reload."""

    @model_validator(mode="after")
    def _tls_files(self) -> GatewaySettings:
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ValueError(
                "GUARDAD_GATEWAY_TLS_CERT_FILE and GUARDAD_GATEWAY_TLS_KEY_FILE are set together"
            )
        if self.tls_cert_file is not None and self.tls_ca_file is None:
            raise ValueError(
                "a client certificate (GUARDAD_GATEWAY_TLS_CERT_FILE) needs GUARDAD_GATEWAY_TLS_CA_FILE"
            )
        return self

    def client_tls(self) -> ClientTls | None:
        """How the gateway secures its calls to the remote services (None: plaintext)."""
        if self.tls_ca_file is None:
            return None
        return ClientTls(self.tls_ca_file, self.tls_cert_file, self.tls_key_file, self.tls_reload_check_s)
