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

COMPILED_MODULES = ("services.logic.rss", "services.logic.features", "services.logic.mln")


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
        if not _is_extension(module):
            continue
        # The files next to the package's source, not the module's __file__: a module of mypyc's group that
        # another one of the group imported first gets a __file__ made up from the shared library's folder.
        package, leaf = name.rsplit(".", 1)
        folder = Path(importlib.import_module(package).__file__ or "").parent
        shims = [folder / f"{leaf}{suffix}" for suffix in importlib.machinery.EXTENSION_SUFFIXES]
        # mypyc puts the compiled code of all the modules in one shared library (setup.py names it
        # ``services/logic/_compiled__mypyc``) that each module's small extension loads: the build is as new as
        # the newer of the two.
        built = [p.stat().st_mtime for p in (*shims, *folder.glob("*__mypyc.*")) if p.is_file()]
        source = folder / f"{leaf}.py"
        if built and source.is_file() and source.stat().st_mtime > max(built):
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
