"""Dependencies point one way: core ← logic, perception, revision ← gateway ← CLI / eval (the Python client
beside the gateway: it speaks the gateway's wire API).

Every import in ``services/`` and ``clients/`` (top level, in functions and under ``TYPE_CHECKING`` alike,
relative ones resolved) is read with :mod:`ast` and checked against the layers below: no service imports a
sibling service (the gateway composes them through its ports), nothing below the CLI imports the CLI, and the
optional extras' heavy modules are not loaded by importing the gateway or the CLI."""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SERVICES = ("logic", "perception", "revision")
# package -> the packages it may import besides itself (services.proto_gen is the generated wire code).
ALLOWED: dict[str, frozenset[str]] = {
    "services.proto_gen": frozenset(),
    "services.core": frozenset({"services.proto_gen"}),
    **{f"services.{s}": frozenset({"services.core", "services.proto_gen"}) for s in SERVICES},
    "services.gateway": frozenset(
        {"services.core", "services.proto_gen", *(f"services.{s}" for s in SERVICES)}
    ),
    # The Python client (clients/python) speaks the gateway's wire API (its schema, the generated stubs).
    "clients.python": frozenset({"services.core", "services.proto_gen", "services.gateway"}),
    "services.eval": frozenset(
        {
            "services.core",
            "services.proto_gen",
            "services.gateway",
            "clients.python",
            *(f"services.{s}" for s in SERVICES),
        }
    ),
    "clients": frozenset(
        {
            "services.core",
            "services.proto_gen",
            "services.gateway",
            "services.eval",
            "clients.python",
            *(f"services.{s}" for s in SERVICES),
        }
    ),
}
# Modules of the optional extras (perception, torchscript, eval) that a base install does not have.
EXTRA_MODULES = ("cv2", "onnx", "onnxruntime", "PIL", "torch", "gymnasium", "highway_env", "matplotlib")


def owner(module: str) -> str | None:
    """The layer a module belongs to: ``services.<part>``, ``clients.python`` (the Python client) or
    ``clients`` (the CLI); None outside the project."""
    parts = module.split(".")
    if parts[0] == "clients":
        return "clients.python" if parts[1:2] == ["python"] else "clients"
    if parts[0] == "services" and len(parts) > 1:
        return f"services.{parts[1]}"
    return None


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path) -> Iterator[tuple[int, str]]:
    """(line, absolute module) of every import in the file, relative ones resolved against its package."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            yield node.lineno, base


def project_files() -> list[Path]:
    files = [*ROOT.glob("services/*/**/*.py"), *ROOT.glob("clients/**/*.py")]  # services/__init__: no layer
    return sorted(f for f in files if "proto_gen" not in f.parts)


def forbidden(path: Path) -> list[str]:
    """'file:line: a imports b' for each import of a layer ``path``'s own layer may not depend on."""
    mine = owner(module_name(path))
    assert mine in ALLOWED, f"{path}: no layer is declared for {mine}"
    out = []
    for line, target in imports(path):
        theirs = owner(target)
        if theirs is not None and theirs != mine and theirs not in ALLOWED[mine]:
            out.append(f"{path.relative_to(ROOT)}:{line}: {mine} imports {target}")
    return out


def test_the_scan_sees_the_project() -> None:
    files = project_files()
    assert len(files) > 100
    assert {owner(module_name(f)) for f in files} == set(ALLOWED) - {"services.proto_gen"}
    # Relative imports resolve against the package, as Python does.
    core = ROOT / "services" / "perception" / "core.py"
    assert "services.perception.detection" in {m for _, m in imports(core)}


def test_no_import_points_up_or_sideways() -> None:
    found = [problem for path in project_files() for problem in forbidden(path)]
    assert not found, "imports against the layers (core ← logic, perception, revision ← gateway ← CLI):\n" + (
        "\n".join(found)
    )


def test_a_forbidden_import_is_caught(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The check itself: a logic module importing the revision, and a core one importing the logic, fail."""
    fake_root = tmp_path
    (fake_root / "services" / "logic").mkdir(parents=True)
    (fake_root / "services" / "core").mkdir(parents=True)
    (fake_root / "services" / "logic" / "bad.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "from services.core.domain import Step\n"
        "from . import engine\n"
        "if TYPE_CHECKING:\n"
        "    from services.revision.core import RevisionCore\n"
    )
    (fake_root / "services" / "core" / "bad.py").write_text("def f():\n    import services.logic.engine\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", fake_root)
    assert forbidden(fake_root / "services" / "logic" / "bad.py") == [
        "services/logic/bad.py:5: services.logic imports services.revision.core"
    ]
    assert forbidden(fake_root / "services" / "core" / "bad.py") == [
        "services/core/bad.py:2: services.core imports services.logic.engine"
    ]


def test_the_gateway_and_the_cli_load_no_extra() -> None:
    """Importing the gateway's composition and the CLI loads none of the extras' modules: perception's are
    imported only when perception is configured (a base install has none of them)."""
    probe = (
        "import sys, clients.cli, services.gateway.app, services.gateway.rest, services.gateway.grpc_service\n"
        f"print(' '.join(m for m in {EXTRA_MODULES!r} if m in sys.modules))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120, check=True
    )
    assert result.stdout.strip() == ""
