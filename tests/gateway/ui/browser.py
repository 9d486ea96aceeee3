"""Headless Chromium for UI tests: Debian's ``chromium`` and ``chromium-driver``, installed with apt-get when
missing (like ``tests/redis_server.py`` does for redis-server), driven by selenium; the gateway they open, on a
real uvicorn in a thread; and a wait for what the page shows."""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Awaitable, Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from services.gateway.core import GatewayCore

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"


def ensure_chromium() -> None:
    """Install chromium and chromium-driver from the distribution's packages if either is missing."""
    if os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER):
        return
    apt = shutil.which("apt-get")
    if apt is None:
        raise RuntimeError(f"{CHROMIUM} / {CHROMEDRIVER} are missing and apt-get is unavailable")
    sudo: list[str] = [] if os.geteuid() == 0 else ["sudo", "-n"]
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    install = [*sudo, apt, "install", "-y", "-q", "chromium", "chromium-driver"]
    if subprocess.run(install, env=env, capture_output=True, timeout=900).returncode != 0:
        subprocess.run([*sudo, apt, "update", "-q"], env=env, capture_output=True, timeout=600)
        result = subprocess.run(install, env=env, capture_output=True, text=True, timeout=900)
        if result.returncode != 0:
            raise RuntimeError(f"could not install chromium: {result.stderr.strip()[-2000:]}")


@contextmanager
def chromium_driver(width: int = 1440, height: int = 1300) -> Iterator[Any]:
    """A headless Chromium WebDriver with a fresh profile, no network chatter of its own; quit on exit."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    ensure_chromium()
    profile = tempfile.TemporaryDirectory(prefix="guardad-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--disable-extensions",
        f"--window-size={width},{height}",
        f"--user-data-dir={profile.name}",
    ):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)
    try:
        driver.set_page_load_timeout(15)
        yield driver
    finally:
        driver.quit()
        profile.cleanup()


@contextmanager
def gateway_in_thread(build: Callable[[], Awaitable[GatewayCore]], name: str) -> Iterator[str]:
    """The gateway core that ``build`` makes, behind its REST app on a real uvicorn on a free port, served from
    a thread with its own event loop (selenium's calls block); yields its base URL, stops and closes on exit."""
    import uvicorn

    from services.core.settings import ServerSettings
    from services.gateway.rest import create_app
    from tests.gateway.conftest import free_port

    port = free_port()
    state: dict[str, Any] = {}
    started = threading.Event()

    async def main() -> None:
        core = await build()
        server = uvicorn.Server(
            uvicorn.Config(
                create_app(ServerSettings(), core), host="127.0.0.1", port=port, log_level="warning"
            )
        )
        state["server"] = server
        task = asyncio.create_task(server.serve())
        while not server.started and not task.done():
            await asyncio.sleep(0.02)
        started.set()
        try:
            await task
        finally:
            await core.close()

    thread = threading.Thread(target=lambda: asyncio.run(main()), name=name)
    thread.start()
    assert started.wait(30), "the gateway did not start"
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        state["server"].should_exit = True
        thread.join(10)


def wait_for(what: Callable[[], Any], timeout_s: float = 8.0, message: str = "") -> Any:
    """``what()`` once it is truthy (an element that is not there yet may raise meanwhile), polled."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            found = what()
            if found:
                return found
        except Exception:  # the element is not there (yet)
            if time.monotonic() > deadline:
                raise
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out: {message}")
        time.sleep(0.05)
