"""``/docs`` in a real browser (headless Chromium, as the inspector's UI test): the Swagger UI page renders the
gateway's operations from assets the server itself serves, so it works without internet access."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from services.core.rest import DOCS_ASSETS
from services.gateway.core import GatewayCore
from tests.gateway.conftest import make_core
from tests.gateway.ui.browser import chromium_driver, gateway_in_thread, wait_for

pytest.importorskip("selenium", reason="selenium is in the dev extra")

from selenium.webdriver.common.by import By  # noqa: E402

SHOTS = Path(__file__).parent / "screenshots"


@pytest.fixture(scope="module")
def server() -> Iterator[str]:
    """The gateway (real logic, memory store) on a real uvicorn."""

    async def build() -> GatewayCore:
        return make_core()

    with gateway_in_thread(build, "docs-test-server") as url:
        yield url


def test_the_page_loads_nothing_from_elsewhere(server: str) -> None:
    page = httpx.get(f"{server}/docs", timeout=10).text
    assert f"{DOCS_ASSETS}/swagger-ui-bundle.js" in page and f"{DOCS_ASSETS}/swagger-ui.css" in page
    assert "https://" not in page and "http://" not in page
    for asset in ("swagger-ui-bundle.js", "swagger-ui.css", "favicon-32x32.png"):
        assert httpx.get(f"{server}{DOCS_ASSETS}/{asset}", timeout=10).status_code == 200
    assert httpx.get(f"{server}/redoc", timeout=10).status_code == 404  # its scripts would come from a CDN


def test_docs_render_the_operations_offline(server: str) -> None:
    SHOTS.mkdir(exist_ok=True)
    with chromium_driver() as driver:
        driver.get(server + "/docs")
        operations = wait_for(
            lambda: driver.find_elements(By.CSS_SELECTOR, ".opblock .opblock-summary-path"),
            timeout_s=15.0,
            message="the operations",
        )
        paths = {op.text.replace("\u200b", "") for op in operations}
        assert {"/v1/guard/check", "/v1/guard/check:batch", "/v1/rules", "/health/ready"} <= paths
        assert driver.find_element(By.CSS_SELECTOR, ".info .title").text.startswith("GuardAD")
        # Everything the page fetched came from this server (the machine may have no internet at all).
        fetched = driver.execute_script("return performance.getEntriesByType('resource').map(e => e.name)")
        assert fetched and all(url.startswith(server) for url in fetched), fetched
        driver.save_screenshot(str(SHOTS / "docs.png"))
