"""Which of the logic's hot modules run compiled, and a way to run their pure-Python source instead.

``setup.py`` compiles the modules of :data:`COMPILED_MODULES` with mypyc when it can; the extension then takes
precedence over the ``.py`` file at import. Both are the same source and give the same results; the benchmark
and the tests compare the two, which needs the pure-Python modules in a process where the extension is built:
:func:`use_pure_python`, called before anything imports them.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

COMPILED_MODULES = ("services.logic.rss", "services.logic.features")


def compiled_modules() -> dict[str, bool]:
    """Per hot module, whether it runs as a compiled extension (imports it)."""
    out = {}
    for name in COMPILED_MODULES:
        module = importlib.import_module(name)
        out[name] = _is_extension(module)
    return out


def stale_extensions() -> list[str]:
    """The hot modules whose compiled build is older than their ``.py`` source (imports them). An extension
    takes precedence over its source, so an edit to the source does nothing until the build is redone
    (``make install``, or ``python setup.py build_ext --inplace``)."""
    out = []
    for name in COMPILED_MODULES:
        module = importlib.import_module(name)
        if not _is_extension(module) or module.__file__ is None:
            continue
        shim = Path(module.__file__)
        # mypyc puts the compiled code of all the modules in one shared library (``<hash>__mypyc``) that each
        # module's small extension loads: the build is as new as the newer of the two.
        built = [shim.stat().st_mtime]
        for other, loaded in list(sys.modules.items()):
            origin = getattr(loaded, "__file__", None)
            if other.endswith("__mypyc") and origin:
                built.append(Path(origin).stat().st_mtime)
        source = shim.with_name(name.rsplit(".", 1)[1] + ".py")
        if source.is_file() and source.stat().st_mtime > max(built):
            out.append(name)
    return out


def _is_extension(module: ModuleType) -> bool:
    origin = getattr(module, "__file__", None) or ""
    return origin.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES))


class _SourceFinder(importlib.abc.MetaPathFinder):
    """Finds the hot modules as their ``.py`` source, ahead of the extension the standard finder prefers."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in COMPILED_MODULES or path is None:
            return None
        leaf = fullname.rsplit(".", 1)[1] + ".py"
        for entry in path:
            source = Path(entry) / leaf
            if source.is_file():
                return importlib.util.spec_from_file_location(fullname, source)
        return None


def use_pure_python() -> None:
    """Import the hot modules from their ``.py`` source in this process from now on. Raises RuntimeError when one
    is already imported as an extension (too late: modules holding references to it would keep it)."""
    loaded = [name for name in COMPILED_MODULES if name in sys.modules and _is_extension(sys.modules[name])]
    if loaded:
        raise RuntimeError(f"already imported compiled: {', '.join(loaded)}")
    if not any(isinstance(f, _SourceFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _SourceFinder())
