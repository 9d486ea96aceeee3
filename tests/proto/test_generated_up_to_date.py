"""The committed generated protobuf code is what scripts/generate_protos.sh produces from proto/ now: the
services' tree and the copy the client distribution ships."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TREES = ("services/proto_gen", "clients/python/guardad_client/_proto")


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.suffix in {".py", ".pyi"}
    }


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("generated")
    subprocess.run(
        ["bash", str(ROOT / "scripts" / "generate_protos.sh"), str(out)],
        check=True,
        capture_output=True,
        env={"PYTHON": sys.executable, "PATH": "/usr/bin:/bin"},
    )
    return out


@pytest.mark.parametrize("tree", TREES)
def test_generated_code_is_up_to_date(fresh: Path, tree: str) -> None:
    generated, committed = _files(fresh / tree), _files(ROOT / tree)
    assert generated, f"the script wrote nothing into {tree}"
    assert sorted(generated) == sorted(committed), f"run `make generate` and commit {tree}"
    stale = [name for name in generated if generated[name] != committed[name]]
    assert not stale, f"generated code in {tree} is out of date ({', '.join(stale)}): run `make generate`"


def test_the_script_writes_only_the_two_trees(fresh: Path) -> None:
    written = {str(p.relative_to(fresh)) for p in fresh.rglob("*") if p.is_file()}
    assert all(any(name.startswith(f"{tree}/") for tree in TREES) for name in written), sorted(written)
