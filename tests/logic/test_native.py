"""The compiled logic modules: which run, that a build is not older than its source, and the pure-Python switch."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from services.logic import native

ROOT = Path(__file__).resolve().parents[2]


def _run(code: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_compiled_modules_names_the_hot_modules() -> None:
    compiled = native.compiled_modules()
    assert set(compiled) == set(native.COMPILED_MODULES)
    assert all(isinstance(v, bool) for v in compiled.values())


def test_setup_and_the_makefile_name_the_same_modules() -> None:
    """setup.py compiles, and the Makefile rebuilds on a change of, exactly the modules native.py reports on (a
    module compiled but not rebuilt on its change would run an old build)."""
    sources = {name.replace(".", "/") + ".py" for name in native.COMPILED_MODULES}
    setup = ast.parse((ROOT / "setup.py").read_text())
    compiled = next(
        node.value
        for node in setup.body
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "COMPILED" for t in node.targets)
    )
    assert set(ast.literal_eval(compiled)) == sources
    rule = next(
        line for line in (ROOT / "Makefile").read_text().splitlines() if line.startswith("$(NATIVE):")
    )
    assert {word for word in rule.split() if word.endswith(".py") and word != "setup.py"} == sources


def test_the_compiled_build_is_not_older_than_its_source() -> None:
    assert native.stale_extensions() == [], (
        "an extension older than its source runs instead of it: rebuild (make install, or "
        "python setup.py build_ext --inplace)"
    )


def test_use_pure_python_imports_the_source() -> None:
    done = _run(
        "import json; from services.logic import native; native.use_pure_python(); "
        "from services.logic import engine, features, mln, rss; "
        "print(json.dumps([native.compiled_modules(), features.__file__, rss.__file__, mln.__file__]))"
    )
    assert done.returncode == 0, done.stderr
    compiled, features_file, rss_file, mln_file = json.loads(done.stdout)
    assert not any(compiled.values())
    assert (
        features_file.endswith("features.py") and rss_file.endswith("rss.py") and mln_file.endswith("mln.py")
    )


def test_use_pure_python_is_refused_once_the_extension_is_imported() -> None:
    if not any(native.compiled_modules().values()):
        pytest.skip("the extension is not built")
    done = _run("from services.logic import native, rss; native.use_pure_python()")
    assert done.returncode != 0
    assert "already imported compiled: services.logic.rss" in done.stderr
