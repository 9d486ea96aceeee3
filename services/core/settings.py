"""Settings shared by every server: where to listen."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


def comma_pairs(value: str, setting: str, form: str, *, show_entry: bool = True) -> list[tuple[str, str]]:
    """The ``left=right`` entries of a comma-separated setting (``form`` names the two sides, e.g.
    ``'key=tenant'``), stripped, in order. An entry without both sides raises ValueError naming the setting and
    the form, and quoting the entry only with ``show_entry`` (never for one that holds a secret)."""
    pairs = []
    for entry in filter(None, (part.strip() for part in value.split(","))):
        left, sep, right = entry.partition("=")
        left, right = left.strip(), right.strip()
        if not sep or not left or not right:
            raise ValueError(
                f"{setting} entries are {form!r}, comma-separated"
                + (f"; got {entry!r}" if show_entry else "")
            )
        pairs.append((left, right))
    return pairs


class ServerSettings(BaseSettings):
    """Network and process settings of a GuardAD server process. Environment prefix ``GUARDAD_``."""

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
    rate limits are then per worker, metrics are gathered from all workers (see ``metrics_dir``). With
    Kubernetes prefer 1 and more replicas."""

    metrics_dir: Path | None = None
    """With more than 1 worker: the directory where the workers keep their metrics (Prometheus multiprocess
    mode), so one scrape of /metrics on any worker sees them all; emptied at start. Default: a fresh temporary
    directory, removed at exit."""

    max_body_bytes: int = Field(default=8 * 1024 * 1024, ge=1024)
    """Largest request body accepted, in bytes (larger ones get 413 before they are parsed)."""

    access_log: bool = True
    """One log line per HTTP request (uvicorn's access log). Off saves its cost per request (about 50 µs of CPU
    on a 2-core Xeon) where the metrics and the audit log are enough."""

    keep_alive_s: int = Field(default=75, ge=1, le=3600)
    """Seconds an idle HTTP keep-alive connection stays open (uvicorn's timeout_keep_alive). It must exceed the
    idle time of the clients and load balancers in front (httpx keeps idle connections 5 s, an AWS ALB 60 s):
    at equal times a client may send a request just as the server closes the connection, and get a connection
    error with no answer (uvicorn's own 5 s did that to httpx clients)."""

    gc_young_threshold: int = Field(default=10_000, ge=100, le=1_000_000)
    """Net allocations of tracked objects between two collections of the garbage collector's youngest
    generation (CPython's first threshold, set when the server starts; CPython's own default is 700). A decision
    allocates thousands of objects, nearly all freed at once by reference counting, but at 700 the requests in
    flight keep crossing the threshold, and each collection walks every object alive then and promotes the
    survivors: 178 young collections per 1,000 REST decisions, 79 µs of CPU per decision (bench/budget.py). At
    10,000: 0.5 collections and 3 µs, for a little more memory held by cyclic garbage between collections."""

    service_token_file: Path | None = None
    """File holding the service token (a Secret): set on an internal service (logic, perception, revision
    served alone), it answers only callers that send it, the gateway (GUARDAD_GATEWAY_SERVICE_TOKEN_FILE); other
    calls get 401 / UNAUTHENTICATED before the tenant they name is read. Health and /metrics stay open. The
    gateway's own API ignores it (its callers use API keys)."""

    tls_cert_file: Path | None = None
    """PEM certificate (chain) of this server; with ``tls_key_file`` both ports serve TLS only (HTTPS and
    gRPC over TLS). Unset: plaintext. Reloaded without a restart when the file changes."""

    tls_key_file: Path | None = None
    """PEM private key of ``tls_cert_file``."""

    tls_client_ca_file: Path | None = None
    """PEM CA bundle for mutual TLS: set, every client (REST and gRPC) must present a certificate this CA
    signed, or the handshake is refused (between services). Unset: no client certificate is asked for (the
    gateway's callers authenticate with API keys)."""

    tls_reload_check_s: float = Field(default=5.0, ge=0.0)
    """How often, at most, a new TLS handshake checks whether the certificate, key or client CA files changed
    (0: at every handshake); changed files are validated and take effect for new connections, a set that does
    not load is logged and the old one stays."""

    @model_validator(mode="after")
    def _tls_files(self) -> ServerSettings:
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ValueError("GUARDAD_TLS_CERT_FILE and GUARDAD_TLS_KEY_FILE are set together")
        if self.tls_client_ca_file is not None and self.tls_cert_file is None:
            raise ValueError(
                "GUARDAD_TLS_CLIENT_CA_FILE (mutual TLS) needs GUARDAD_TLS_CERT_FILE and _KEY_FILE"
            )
        return self
