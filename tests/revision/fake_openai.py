"""An adversarial OpenAI-compatible chat-completions server for tests: a real uvicorn app on a free port, in
a thread of its own (so any test's event loop can use it).

Each request's behaviour is scripted by its URL: ``{url}/{sid}/{script}/v1`` is a base URL whose n-th request
follows the n-th comma-separated behaviour of ``script`` (the last one repeats). ``sid`` keeps scripts of
different tests apart and names their recorded requests (``server.requests(sid)``). Behaviours:

- ``act<i>``: answers action ``i`` (``Action.from_index(i).describe()``) in whatever form was asked for
  (JSON for response_format, the bare key for a grammar, text otherwise): a well-behaved model;
- ``plain<i>``: answers action ``i`` as plain text, ignoring any structured-output constraint;
- ``letter<X>``: answers the letter ``X`` in the form asked for;
- ``lp<X>``: one token with top logprobs, ``X`` the most likely letter, then the others (for scoring);
- ``reject<i>``: 400 for ``response_format`` of type json_schema, else like ``act<i>``;
- ``rejectformat<i>``: 400 for any ``response_format``, else like ``act<i>``;
- ``garbage``, ``empty``, ``null``, ``nojson``, ``nochoices``, ``huge`` (a 2 MB reply): malformed replies;
- ``e500``, ``e429``, ``e400``: that HTTP status;
- ``slow<ms>_<i>``: waits ``ms`` then ``act<i>``; ``hang``: never answers; ``drip``: sends the headers,
  then a byte every 50 ms, never finishing.
"""

from __future__ import annotations

import asyncio
import json
import re
import threading
import time
import uuid
from collections import defaultdict
from collections.abc import AsyncIterator
from typing import Any

import uvicorn
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import JSONResponse, Response, StreamingResponse
from starlette.routing import Route

from services.core.domain import Action
from tests.redis_server import free_port

HANG_LIMIT_S = 30.0  # a hanging handler gives up on its own eventually, so shutdown never waits long


def _reply(content: str | None, **choice: Any) -> JSONResponse:
    return JSONResponse(
        {
            "id": "fake",
            "object": "chat.completion",
            "choices": [
                {
                    "index": 0,
                    "message": {"role": "assistant", "content": content},
                    "finish_reason": "stop",
                    **choice,
                }
            ],
        }
    )


def _conforming(body: dict[str, Any], key: str) -> str:
    fmt = body.get("response_format")
    if isinstance(fmt, dict) and fmt.get("type") in ("json_schema", "json_object"):
        return json.dumps({"action": key})
    return key


class FakeOpenAI:
    def __init__(self) -> None:
        self.port = free_port()
        self._lock = threading.Lock()
        self._counts: dict[str, int] = defaultdict(int)
        self._requests: dict[str, list[dict[str, Any]]] = defaultdict(list)
        self._headers: dict[str, list[dict[str, str]]] = defaultdict(list)
        app = Starlette(routes=[Route("/{sid}/{script}/v1/chat/completions", self._handle, methods=["POST"])])
        config = uvicorn.Config(
            app,
            host="127.0.0.1",
            port=self.port,
            log_level="critical",
            access_log=False,
            lifespan="off",
            ws="none",
            timeout_graceful_shutdown=1,
        )
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="fake-openai", daemon=True)

    def start(self) -> None:
        self._thread.start()
        deadline = time.monotonic() + 10
        while not self._server.started:
            if time.monotonic() > deadline or not self._thread.is_alive():
                raise RuntimeError("the fake OpenAI server did not start")
            time.sleep(0.01)

    def stop(self) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=10)

    def base_url(self, script: str, sid: str | None = None) -> str:
        """A fresh endpoint following ``script``; ``sid`` names it (a new one by default)."""
        return f"http://127.0.0.1:{self.port}/{sid or uuid.uuid4().hex}/{script}/v1"

    def requests(self, sid: str) -> list[dict[str, Any]]:
        with self._lock:
            return list(self._requests[sid])

    def headers(self, sid: str) -> list[dict[str, str]]:
        """The headers of each request to ``sid``'s endpoint (lower-case names)."""
        with self._lock:
            return list(self._headers[sid])

    async def _handle(self, request: Request) -> Response:
        sid, script = request.path_params["sid"], request.path_params["script"]
        body = await request.json()
        with self._lock:
            n = self._counts[sid]
            self._counts[sid] += 1
            self._requests[sid].append(body)
            self._headers[sid].append(dict(request.headers))
        steps = script.split(",")
        return await self._behave(steps[min(n, len(steps) - 1)], body, request)

    async def _behave(self, behaviour: str, body: dict[str, Any], request: Request) -> Response:
        if m := re.fullmatch(r"act(\d+)", behaviour):
            return _reply(_conforming(body, Action.from_index(int(m[1])).describe()))
        if m := re.fullmatch(r"plain(\d+)", behaviour):
            return _reply(f"I think the car should {Action.from_index(int(m[1])).describe()}.")
        if m := re.fullmatch(r"letter([A-Z])", behaviour):
            return _reply(_conforming(body, m[1]))
        if m := re.fullmatch(r"lp([A-Z])", behaviour):
            tops = [{"token": m[1], "logprob": -0.1}] + [
                {"token": f" {x}", "logprob": -2.0 - i}
                for i, x in enumerate("ABCDEFGHIJKLMNOPQRST")
                if x != m[1]
            ]
            return _reply(
                m[1], logprobs={"content": [{"token": m[1], "logprob": -0.1, "top_logprobs": tops}]}
            )
        if m := re.fullmatch(r"reject(\d+)", behaviour):
            fmt = body.get("response_format")
            if isinstance(fmt, dict) and fmt.get("type") == "json_schema":
                return JSONResponse({"error": "json_schema is not supported"}, status_code=400)
            return _reply(_conforming(body, Action.from_index(int(m[1])).describe()))
        if m := re.fullmatch(r"rejectformat(\d+)", behaviour):
            if "response_format" in body:
                return JSONResponse({"error": "response_format is not supported"}, status_code=400)
            return _reply(Action.from_index(int(m[1])).describe())
        if m := re.fullmatch(r"slow(\d+)_(\d+)", behaviour):
            await asyncio.sleep(int(m[1]) / 1000.0)
            return _reply(_conforming(body, Action.from_index(int(m[2])).describe()))
        if m := re.fullmatch(r"e(\d{3})", behaviour):
            return JSONResponse({"error": "scripted"}, status_code=int(m[1]))
        if behaviour == "garbage":
            return _reply("}}{{ ### lorem ipsum dolor \u0000 sit amet, purple monkey dishwasher")
        if behaviour == "empty":
            return _reply("")
        if behaviour == "null":
            return _reply(None)
        if behaviour == "nojson":
            return Response(b"<html>definitely not json", media_type="text/html")
        if behaviour == "nochoices":
            return JSONResponse({"choices": []})
        if behaviour == "huge":
            return _reply("accelerate " * 200_000)
        if behaviour == "hang":
            deadline = time.monotonic() + HANG_LIMIT_S
            while time.monotonic() < deadline and not await request.is_disconnected():
                await asyncio.sleep(0.05)
            return Response(status_code=499)
        if behaviour == "drip":
            return StreamingResponse(_drip(), media_type="application/json")
        raise ValueError(f"unknown behaviour {behaviour!r}")


async def _drip() -> AsyncIterator[bytes]:
    yield b'{"choices": [{"message": {"content": "'
    deadline = time.monotonic() + HANG_LIMIT_S
    while time.monotonic() < deadline:
        await asyncio.sleep(0.05)
        yield b"a"
