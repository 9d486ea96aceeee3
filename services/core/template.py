"""The template prompt generator G(Zhat_t): violated constraints -> one short, deterministic instruction."""

from __future__ import annotations

from collections.abc import Sequence

from services.core import action_space
from services.core.domain import ViolatedConstraint


def verbalize(
    violated: Sequence[ViolatedConstraint], safe_mask: int, *, unparseable: str | None = None
) -> str:
    """E.g. "Red light detected. Only actions that stop or decelerate are allowed."."""
    sentences: list[str] = []
    if unparseable is not None:
        sentences.append(f"The previous answer could not be understood ({unparseable}).")
    seen: set[str] = set()
    for v in violated:
        reason = v.reason.strip()
        if reason and reason not in seen:
            seen.add(reason)
            sentences.append(reason if reason.endswith((".", "!", "?")) else reason + ".")
    sentences.append(f"Only actions that {action_space.describe(safe_mask)} are allowed.")
    return " ".join(sentences)
