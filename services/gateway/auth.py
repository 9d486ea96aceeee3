"""API keys -> tenants. Keys are compared in constant time and never logged."""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Iterable
from pathlib import Path

from services.core.errors import Forbidden, InvalidInput, Unauthenticated
from services.core.settings import comma_pairs
from services.gateway.settings import GatewaySettings

DEFAULT_TENANT = "default"


def _digest(key: str) -> bytes:
    return hashlib.sha256(key.encode()).digest()


class ApiKeyAuth:
    """Resolves the tenant of a request from its API key (``Authorization: Bearer <key>`` or gRPC metadata)."""

    def __init__(
        self, keys: dict[str, str], *, admin_keys: Iterable[str] = (), disabled: bool = False
    ) -> None:
        self.disabled = disabled
        self._tenants = {_digest(k): t for k, t in keys.items()}
        self._admins = [_digest(k) for k in admin_keys]
        if any(d in self._tenants for d in self._admins):
            raise InvalidInput("an admin key (GUARDAD_GATEWAY_ADMIN_API_KEYS) is also a tenant's API key")

    @classmethod
    def from_settings(cls, settings: GatewaySettings) -> ApiKeyAuth:
        try:  # an entry is not quoted: it holds a key
            keys = dict(
                comma_pairs(settings.api_keys, "GUARDAD_GATEWAY_API_KEYS", "key=tenant", show_entry=False)
            )
        except ValueError as exc:
            raise InvalidInput(str(exc)) from None
        if settings.api_keys_file is not None:
            keys.update(_read_keys_file(settings.api_keys_file))
        if not keys and not settings.auth_disabled:
            raise InvalidInput(
                "no API keys configured: set GUARDAD_GATEWAY_API_KEYS or GUARDAD_GATEWAY_API_KEYS_FILE, "
                "or GUARDAD_GATEWAY_AUTH_DISABLED=true for local use"
            )
        admins = [k.strip() for k in settings.admin_api_keys.split(",") if k.strip()]
        return cls(keys, admin_keys=admins, disabled=settings.auth_disabled)

    def tenant(self, authorization: str | None) -> str:
        """The tenant for an ``Authorization`` header value (or gRPC ``authorization`` metadata)."""
        if self.disabled:
            return DEFAULT_TENANT
        wanted = _bearer(authorization)
        for digest, tenant in self._tenants.items():
            if hmac.compare_digest(digest, wanted):
                return tenant
        raise Forbidden("unknown API key")

    def admin(self, authorization: str | None) -> None:
        """Pass an admin key (any request when auth is disabled); refuse tenant keys and unknown ones."""
        if self.disabled:
            return
        wanted = _bearer(authorization)
        if any(hmac.compare_digest(digest, wanted) for digest in self._admins):
            return
        if any(hmac.compare_digest(digest, wanted) for digest in self._tenants):
            raise Forbidden(
                "this endpoint needs an admin key (GUARDAD_GATEWAY_ADMIN_API_KEYS), not a tenant's"
            )
        raise Forbidden("unknown API key")


def _bearer(authorization: str | None) -> bytes:
    """The digest of the key in ``Bearer <key>``."""
    if not authorization:
        raise Unauthenticated("missing API key: send 'Authorization: Bearer <key>'")
    scheme, _, key = authorization.strip().partition(" ")
    if scheme.lower() != "bearer" or not key.strip():
        raise Unauthenticated("malformed Authorization header: expected 'Bearer <key>'")
    return _digest(key.strip())


def _read_keys_file(path: Path) -> dict[str, str]:
    keys: dict[str, str] = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise InvalidInput(f"cannot read the API keys file {path}: {exc.strerror}") from exc
    for n, raw in enumerate(lines, start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2:
            raise InvalidInput(f"{path}:{n}: expected 'key tenant'")
        keys[parts[0]] = parts[1]
    return keys
