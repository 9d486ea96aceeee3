"""Dependencies point one way: guardad_client ← core ← logic, perception, revision ← gateway ← CLI / eval.

The Python client (``clients/python/guardad_client``, its own distribution) is the bottom layer: it imports
nothing of the project, and nothing outside the standard library but its three dependencies; the core re-exports
its error table, and the CLI and the evaluation call servers through it.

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
CLIENT = "guardad_client"
# package -> the packages it may import besides itself (services.proto_gen is the generated wire code). The
# services reach the client's table through services.core.errors, so only the core imports the client directly,
# and the eval harness and the CLI, which call servers through it.
ALLOWED: dict[str, frozenset[str]] = {
    CLIENT: frozenset(),
    "services.proto_gen": frozenset(),
    "services.core": frozenset({"services.proto_gen", CLIENT}),
    **{f"services.{s}": frozenset({"services.core", "services.proto_gen"}) for s in SERVICES},
    "services.gateway": frozenset(
        {"services.core", "services.proto_gen", *(f"services.{s}" for s in SERVICES)}
    ),
    "services.eval": frozenset(
        {
            "services.core",
            "services.proto_gen",
            "services.gateway",
            CLIENT,
            *(f"services.{s}" for s in SERVICES),
        }
    ),
    "clients": frozenset(
        {
            "services.core",
            "services.proto_gen",
            "services.gateway",
            "services.eval",
            CLIENT,
            *(f"services.{s}" for s in SERVICES),
        }
    ),
}
# What the client distribution may import besides the standard library and itself: its dependencies.
CLIENT_DEPENDENCIES = frozenset({"httpx", "grpc", "google.protobuf"})
# Modules of the optional extras (perception, torchscript, eval) that a base install does not have.
EXTRA_MODULES = ("cv2", "onnx", "onnxruntime", "PIL", "torch", "gymnasium", "highway_env", "matplotlib")


def owner(module: str) -> str | None:
    """The layer a module belongs to: ``services.<part>``, ``guardad_client`` (the Python client) or
    ``clients`` (the CLI); None outside the project."""
    parts = module.split(".")
    if parts[0] in ("clients", CLIENT):
        return parts[0]
    if parts[0] == "services" and len(parts) > 1:
        return f"services.{parts[1]}"
    return None


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[:2] == ["clients", "python"]:  # the client distribution's root: its package is guardad_client
        parts = parts[2:]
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
    return sorted(f for f in files if "proto_gen" not in f.parts and "_proto" not in f.parts)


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


def test_the_client_needs_only_its_dependencies() -> None:
    """The client distribution imports the standard library, itself and httpx, grpcio and protobuf only (its
    pyproject's dependencies): nothing of the servers (pydantic, FastAPI, Redis, grpcio-status ...)."""
    client = ROOT / "clients" / "python" / CLIENT
    assert (client / "py.typed").is_file()
    found = []
    for path in sorted(client.rglob("*.py")):
        for line, target in imports(path):
            top = target.split(".")[0]
            if top in sys.stdlib_module_names or top == CLIENT or top == "__future__":
                continue
            if not any(target == d or target.startswith(f"{d}.") for d in CLIENT_DEPENDENCIES):
                found.append(f"{path.relative_to(ROOT)}:{line}: {target}")
    assert not found, "the client imports beyond httpx, grpcio and protobuf:\n" + "\n".join(found)


def test_a_forbidden_import_is_caught(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The check itself: a logic module importing the revision, a core one importing the logic, and the
    client importing anything of the services, fail."""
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
    (fake_root / "clients" / "python" / CLIENT).mkdir(parents=True)
    (fake_root / "clients" / "python" / CLIENT / "bad.py").write_text("from services.core import errors\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", fake_root)
    assert forbidden(fake_root / "services" / "logic" / "bad.py") == [
        "services/logic/bad.py:5: services.logic imports services.revision.core"
    ]
    assert forbidden(fake_root / "services" / "core" / "bad.py") == [
        "services/core/bad.py:2: services.core imports services.logic.engine"
    ]
    assert forbidden(fake_root / "clients" / "python" / CLIENT / "bad.py") == [
        "clients/python/guardad_client/bad.py:1: guardad_client imports services.core"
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
