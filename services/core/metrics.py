"""Prometheus plumbing shared by the servers: the exposition (one worker, or every worker of a multi-worker
server), the build-info gauge, and the error label both transports count with.

With ``GUARDAD_WORKERS`` > 1 the supervising process gives the workers one directory
(:func:`multiprocess_directory`, Prometheus' multiprocess mode: each worker writes its samples to memory-mapped
files there) and :func:`exposition` in any worker reads them all, so a scrape that reaches one worker sees
the sums of every worker's counters and histograms. Gauges say how they combine (``multiprocess_mode``: the
most recent value for a dependency's state, the maximum for the version gauges); in one process those modes
change nothing.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from http import HTTPStatus
from pathlib import Path
from weakref import WeakKeyDictionary

from prometheus_client import CollectorRegistry, Gauge, generate_latest
from prometheus_client.multiprocess import MultiProcessCollector

from services.core.errors import ERRORS

#: The environment variable prometheus_client reads, at import, to write its samples to files.
MULTIPROCESS_ENV = "PROMETHEUS_MULTIPROC_DIR"


@contextmanager
def multiprocess_directory(directory: Path | None) -> Iterator[Path]:
    """Set the multiprocess directory for the worker processes started inside (they inherit the
    environment): ``directory``, emptied first (samples of an earlier run would be added to this one's), or a
    fresh temporary one, removed after."""
    made = directory is None
    path = Path(tempfile.mkdtemp(prefix="guardad-metrics-")) if directory is None else directory
    if not made:
        path.mkdir(parents=True, exist_ok=True)
        for entry in path.glob("*.db"):
            entry.unlink()
    previous = os.environ.get(MULTIPROCESS_ENV)
    os.environ[MULTIPROCESS_ENV] = str(path)
    try:
        yield path
    finally:
        if previous is None:
            os.environ.pop(MULTIPROCESS_ENV, None)
        else:
            os.environ[MULTIPROCESS_ENV] = previous
        if made:
            shutil.rmtree(path, ignore_errors=True)


def exposition(registry: CollectorRegistry) -> bytes:
    """The text exposition of ``registry``, or, in a multi-worker server, of every worker's samples."""
    directory = os.environ.get(MULTIPROCESS_ENV)
    if not directory:
        return generate_latest(registry)
    combined = CollectorRegistry()
    MultiProcessCollector(combined, path=directory)  # type: ignore[no-untyped-call]
    return generate_latest(combined)


_BUILD_INFO: WeakKeyDictionary[CollectorRegistry, Gauge] = WeakKeyDictionary()


def build_info_gauge(registry: CollectorRegistry) -> Gauge:
    """``guardad_build_info{version,rules_version}`` on ``registry`` (one per registry, shared by the parts
    that report on it: the logic sets the rules it decides with, a gateway over a remote logic an empty one)."""
    gauge = _BUILD_INFO.get(registry)
    if gauge is None:
        gauge = _BUILD_INFO[registry] = Gauge(
            "guardad_build_info",
            "1 for the server version this process runs and the content hash of the rule set it decides with "
            "(rules_version; empty where a remote logic service decides).",
            ["version", "rules_version"],
            registry=registry,
            multiprocess_mode="max",
        )
    return gauge


def set_build_info(gauge: Gauge, version: str, rules_version: str, previous: str | None = None) -> None:
    """Report ``rules_version`` (after ``previous``, whose series goes to 0 and is removed: a worker's
    multiprocess file keeps what it wrote, so 0 is what the other readers see)."""
    if previous is not None and previous != rules_version:
        gauge.labels(version, previous).set(0)
        gauge.remove(version, previous)
    gauge.labels(version, rules_version).set(1)


_REASON_BY_HTTP: dict[int, str] = {}
_REASON_BY_GRPC: dict[str, str] = {}
for _cls in ERRORS:  # the first class with a status or code is the one it stands for
    _REASON_BY_HTTP.setdefault(_cls.status_code, _cls.reason)
    _REASON_BY_GRPC.setdefault(_cls.grpc_code, _cls.reason)


def http_error_reason(status: int) -> str:
    """The error label of an HTTP error a server answered: the table's reason for its status (400 →
    INVALID_INPUT, 503 → NOT_READY, 500 → INTERNAL), else the status's name (METHOD_NOT_ALLOWED)."""
    reason = _REASON_BY_HTTP.get(status)
    if reason is not None:
        return reason
    try:
        return HTTPStatus(status).name
    except ValueError:
        return f"HTTP_{status}"


def grpc_error_reason(code: str) -> str:
    """The error label of a gRPC status a server answered: the table's reason for its code (INVALID_ARGUMENT →
    INVALID_INPUT, UNAVAILABLE → NOT_READY, RESOURCE_EXHAUSTED → RATE_LIMITED), else the code's name
    (UNIMPLEMENTED, CANCELLED). The same error counts the same over REST and gRPC."""
    return _REASON_BY_GRPC.get(code, code)
