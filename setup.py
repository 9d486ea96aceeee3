"""Optional compiled build of the logic's hot modules (mypyc); pyproject.toml holds the rest of the metadata.

The modules in ``COMPILED`` are compiled with mypyc from their own (unchanged) Python source when mypyc and a C
compiler are there; the extension then takes precedence over the ``.py`` file at import. Without either (or with
``GUARDAD_PURE_PYTHON=1``) the install is the pure-Python package, which gives the same results, slower.
"""

from __future__ import annotations

import os
import sys
from typing import Any

from setuptools import setup  # type: ignore[import-untyped]
from setuptools.command.build_ext import build_ext  # type: ignore[import-untyped]

COMPILED = ["services/logic/rss.py", "services/logic/features.py", "services/logic/mln.py"]


class OptionalBuildExt(build_ext):  # type: ignore[misc]
    """build_ext that leaves the pure-Python modules in place when the extension cannot be compiled."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as exc:  # no compiler, missing headers, ...: the pure-Python modules stay
            print(f"guardad: compiled logic modules not built ({exc}); using pure Python", file=sys.stderr)

    def build_extension(self, ext: Any) -> None:
        try:
            super().build_extension(ext)
        except Exception as exc:
            print(f"guardad: {ext.name} not compiled ({exc}); using pure Python", file=sys.stderr)


def extensions() -> list[Any]:
    if os.environ.get("GUARDAD_PURE_PYTHON", "") not in ("", "0"):
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        print("guardad: mypyc not available; the logic modules stay pure Python", file=sys.stderr)
        return []
    try:
        # No project mypy config (its pydantic plugin may not be installed in an isolated build environment);
        # what cannot be found is typed Any, which mypyc compiles as ordinary Python objects.
        # The shared library of the group inside the package (services/logic/_compiled__mypyc...so), not at the
        # top level: an installed console script (guardad) does not have the source tree's root on sys.path.
        return list(
            mypycify(
                ["--config-file=", "--ignore-missing-imports", *COMPILED],
                opt_level="3",
                group_name="services.logic._compiled",
            )
        )
    except BaseException as exc:  # mypyc reports type errors by raising SystemExit
        print(f"guardad: mypyc failed ({exc!r}); the logic modules stay pure Python", file=sys.stderr)
        return []


setup(ext_modules=extensions(), cmdclass={"build_ext": OptionalBuildExt})
