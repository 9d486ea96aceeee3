"""The logic benchmark against an earlier revision (bench/logic.py ``compare --baseline-rev``): the revision is
checked out into a temporary worktree, timed interleaved with this checkout, and removed again."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from bench.logic import ROOT, checkout, compare

# The logic before issue #13's physics: the step time that issue's speed target refers to.
BEFORE_PHYSICS = "1bbf4a7^"


def _has_revision(rev: str) -> bool:
    done = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"], capture_output=True
    )
    return done.returncode == 0


@pytest.mark.skipif(not _has_revision(BEFORE_PHYSICS), reason="a shallow clone without that revision")
def test_a_revision_is_timed_against_this_checkout_and_removed(tmp_path: Path) -> None:
    with checkout(BEFORE_PHYSICS) as tree:
        assert (tree / "services" / "logic" / "engine.py").exists()
        assert not (tree / "services" / "logic" / "rss.py").exists()  # the physics came after it
        results = compare(
            tmp_path, tree, pairs=1, steps=5, rounds=1, results_name="vs_before", label="before"
        )
    assert not tree.exists()
    worktrees = subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "list"], capture_output=True, text=True, check=True
    ).stdout
    assert str(tree) not in worktrees

    summary = results["summary"]
    assert set(summary) == {"baseline", "this (compiled)", "this (pure Python)"}
    this = summary["this (compiled)"]
    assert this["physics_median_us"] > 0.0 and this["no_physics_median_us"] > 0.0
    assert this["physics_vs_baseline"] == round(
        this["physics_median_us"] / summary["baseline"]["physics_median_us"], 3
    )
    written = json.loads((tmp_path / "vs_before.json").read_text())
    assert written["summary"] == summary
    report = (tmp_path / "vs_before.md").read_text()
    assert "Baseline: before." in report
    assert f"{this['physics_vs_baseline']}x wall" in report
