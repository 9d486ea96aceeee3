"""API keys from the gateway's settings (services/gateway/auth.py)."""

from __future__ import annotations

import pytest

from services.core.errors import InvalidInput
from services.gateway.auth import ApiKeyAuth
from services.gateway.settings import GatewaySettings


def test_keys_name_their_tenants() -> None:
    auth = ApiKeyAuth.from_settings(GatewaySettings(api_keys="k1=acme, k2 = beta"))
    assert auth.tenant("Bearer k1") == "acme"
    assert auth.tenant("Bearer k2") == "beta"


def test_a_malformed_entry_is_refused_without_showing_its_key() -> None:
    with pytest.raises(InvalidInput) as raised:
        ApiKeyAuth.from_settings(GatewaySettings(api_keys="k1=acme,s3cr3t-without-tenant"))
    assert "GUARDAD_GATEWAY_API_KEYS entries are 'key=tenant'" in raised.value.message
    assert "s3cr3t" not in raised.value.message
