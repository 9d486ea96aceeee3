"""Parsing shared by the settings of every service (services/core/settings.py)."""

from __future__ import annotations

import pytest

from services.core.settings import comma_pairs


def test_comma_pairs_are_stripped_in_order_and_empty_entries_skipped() -> None:
    assert comma_pairs(" a = 1 ,, b=2=3 ,", "X", "name=value") == [("a", "1"), ("b", "2=3")]
    assert comma_pairs("", "X", "name=value") == []


@pytest.mark.parametrize("entry", ["a", "=1", "a=", " = "])
def test_an_entry_without_both_sides_names_the_setting_and_the_form(entry: str) -> None:
    with pytest.raises(ValueError, match=r"^X entries are 'name=value', comma-separated; got ") as raised:
        comma_pairs(f"ok=1,{entry}", "X", "name=value")
    assert repr(entry.strip()) in str(raised.value)


def test_a_secret_entry_is_not_quoted() -> None:
    with pytest.raises(ValueError) as raised:
        comma_pairs("s3cr3t-key", "GUARDAD_GATEWAY_API_KEYS", "key=tenant", show_entry=False)
    assert str(raised.value) == "GUARDAD_GATEWAY_API_KEYS entries are 'key=tenant', comma-separated"
