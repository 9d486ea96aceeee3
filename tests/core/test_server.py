"""The REST server as ``guardad serve`` builds it (uvicorn over the app): the access log follows its setting."""

from __future__ import annotations

import asyncio
import gc

import httpx
import pytest
from fastapi import FastAPI

from services.core.server import configure_gc, rest_server
from services.core.settings import ServerSettings
from tests.redis_server import free_port


@pytest.mark.parametrize("access_log", [True, False])
async def test_the_access_log_follows_its_setting(
    access_log: bool, capfd: pytest.CaptureFixture[str]
) -> None:
    app = FastAPI()

    @app.get("/ping")
    async def ping() -> dict[str, bool]:
        return {"ok": True}

    port = free_port()
    server = rest_server(app, ServerSettings(port=port, access_log=access_log), None)
    task = asyncio.create_task(server.serve())
    try:
        while not server.started:
            await asyncio.sleep(0.02)
        async with httpx.AsyncClient() as client:
            assert (await client.get(f"http://127.0.0.1:{port}/ping")).status_code == 200
    finally:
        server.should_exit = True
        await task
    out, err = capfd.readouterr()
    # uvicorn's access line: '127.0.0.1:PORT - "GET /ping HTTP/1.1" 200'
    assert ('"GET /ping HTTP/1.1" 200' in out + err) is access_log


async def test_an_idle_connection_is_closed_after_the_keep_alive_and_not_before() -> None:
    app = FastAPI()

    @app.get("/ping")
    async def ping() -> dict[str, bool]:
        return {"ok": True}

    port = free_port()
    server = rest_server(app, ServerSettings(port=port, access_log=False, keep_alive_s=1), None)
    task = asyncio.create_task(server.serve())
    request = b"GET /ping HTTP/1.1\r\nhost: test\r\n\r\n"
    try:
        while not server.started:
            await asyncio.sleep(0.02)
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        for idle_s in (0.0, 0.4):  # within the keep-alive the same connection answers again
            await asyncio.sleep(idle_s)
            writer.write(request)
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 2.0)
            assert head.startswith(b"HTTP/1.1 200"), head
            length = int(
                next(h for h in head.split(b"\r\n") if h.lower().startswith(b"content-length")).split(b":")[1]
            )
            await reader.readexactly(length)
        # Idle past the keep-alive: the server closes it (EOF), well before the 75 s default would.
        assert await asyncio.wait_for(reader.read(1), 3.0) == b""
        writer.close()
    finally:
        server.should_exit = True
        await task


def test_serving_freezes_what_is_built_and_sets_the_young_threshold_only() -> None:
    before = gc.get_threshold()
    gc.unfreeze()
    try:
        configure_gc(ServerSettings(gc_young_threshold=12_345))
        assert gc.get_threshold() == (12_345, before[1], before[2])
        assert gc.get_freeze_count() > 10_000  # this process's modules and objects, out of the full passes
    finally:
        gc.unfreeze()
        gc.set_threshold(*before)
    with pytest.raises(ValueError, match="gc_young_threshold"):
        ServerSettings(gc_young_threshold=0)  # 0 would switch automatic collection off
