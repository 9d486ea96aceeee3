"""The version of this GuardAD server, as installed (what every decision reports as ``server_version``)."""

from __future__ import annotations

from importlib import metadata


def _installed_version() -> str:
    try:
        return metadata.version("guardad")
    except metadata.PackageNotFoundError:  # run from a source tree that is not installed
        return "0+unknown"


SERVER_VERSION = _installed_version()
