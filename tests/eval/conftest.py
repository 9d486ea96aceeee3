"""highway-env renders nothing here (kinematics observations only), but pygame is imported: keep it headless."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

pytest.importorskip("highway_env", reason="the eval extra is not installed: pip install '.[eval]'")
