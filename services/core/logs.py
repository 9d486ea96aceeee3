"""Structured logs: one JSON object per line on stderr, for the guardad loggers."""

from __future__ import annotations

import json
import logging
import os
import sys
import time


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, object] = {
            "ts": round(record.created, 3),
            "level": record.levelname.lower(),
            "logger": record.name,
        }
        message = record.getMessage()
        try:
            payload = json.loads(message)  # audit records are already JSON objects
        except ValueError:
            payload = None
        if isinstance(payload, dict):
            entry.update(payload)
        else:
            entry["message"] = message
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


def configure_logging(level: str | None = None) -> None:
    """JSON lines on stderr for ``guardad*`` loggers (``GUARDAD_LOG_LEVEL``, default INFO)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter())
    logger = logging.getLogger("guardad")
    logger.handlers[:] = [handler]
    logger.setLevel((level or os.environ.get("GUARDAD_LOG_LEVEL", "INFO")).upper())
    logger.propagate = False
    logging.Formatter.converter = time.gmtime
