"""Sample photos: the cache short-circuits, and fetch failures say why (no registry traffic here)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from services.perception import samples
from services.perception.samples import SampleUnavailable, sample_image


def test_cached_samples_are_used_as_they_are(tmp_path: Path) -> None:
    cached = tmp_path / "test-images" / "bus.jpg"
    cached.parent.mkdir()
    cached.write_bytes(b"\xff\xd8 cached")
    assert sample_image("bus.jpg", tmp_path) == cached


def test_unknown_samples_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown sample"):
        sample_image("cat.jpg", tmp_path)


def test_a_failing_fetch_is_sample_unavailable(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "executable", str(tmp_path / "no-python"))
    with pytest.raises(SampleUnavailable, match="could not run"):
        sample_image("bus.jpg", tmp_path)
    monkeypatch.setattr(samples, "DARKNET_DOG", tmp_path / "not-installed.jpg")
    monkeypatch.setenv("PATH", str(tmp_path / "empty-bin"))
    with pytest.raises(SampleUnavailable, match="apt-get"):
        sample_image("dog.jpg", tmp_path)
    assert not (tmp_path / "test-images" / "bus.jpg").exists()
