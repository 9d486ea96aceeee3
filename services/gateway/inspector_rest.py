"""The decision inspector over HTTP: the history API (JSON, frames, a live event stream) and the web UI.

API routes take the same ``Authorization: Bearer <key>`` as the rest of the API and only show the caller's
tenant. The event stream takes the header too: the UI reads it with ``fetch`` (``EventSource`` cannot send
headers), so an API key never appears in a URL, an access log or the browser history. The UI pages
themselves hold no data (it is fetched with the key), so they are served without auth.
"""

from __future__ import annotations

import html
from collections.abc import AsyncIterator
from importlib import resources
from typing import Annotated, Any

from fastapi import FastAPI, Header, Path, Query, Response
from fastapi.responses import HTMLResponse, StreamingResponse
from pydantic import BaseModel

from services.core.domain import MAX_SEQ
from services.core.errors import NotFound
from services.core.rest import error_responses
from services.gateway.core import GatewayCore
from services.gateway.history import FrameOverlay, HistoryEntry, SessionSummary, entry_json
from services.gateway.inspector import Inspector

Authorization = Annotated[str | None, Header(description="Bearer <API key>")]
SessionId = Annotated[str, Path(min_length=1, max_length=256, description="the session")]
Seq = Annotated[int, Path(ge=0, le=MAX_SEQ, description="the step's sequence number")]
Limit = Annotated[int, Query(ge=1, le=100_000, description="at most this many (capped at what is kept)")]

_READ_ERRORS = error_responses(400, 401, 403, 404, 503)
_FRAME_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "description": "The frame as the step sent it",
        "content": {"image/jpeg": {"schema": {"type": "string", "format": "binary"}}, "image/png": {}},
    },
    **_READ_ERRORS,
}
_STATIC = {"inspector.js": "text/javascript", "inspector.css": "text/css"}
# Nothing external loads: scripts, styles, images and connections stay on this origin (frames are blobs).
_CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
    "connect-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)


class SessionsResponse(BaseModel):
    sessions: list[SessionSummary]


class DecisionsResponse(BaseModel):
    session_id: str
    decisions: list[HistoryEntry]


def add_inspector_routes(app: FastAPI, core: GatewayCore) -> None:
    def inspector() -> Inspector:
        if core.inspector is None:
            raise NotFound("the decision inspector is off (GUARDAD_GATEWAY_HISTORY_STORE=off)")
        return core.inspector

    max_decisions = core.settings.history_max_decisions
    max_sessions = core.settings.history_max_sessions

    @app.get("/v1/sessions", response_model=SessionsResponse, responses=_READ_ERRORS)
    async def sessions(
        authorization: Authorization = None,
        limit: Limit = 100,
    ) -> SessionsResponse:
        """The tenant's recently active sessions, newest first, with counts of steps, violations, revisions,
        fallbacks and degraded answers."""
        tenant = core.authenticate(authorization)
        found = await inspector().history.sessions(tenant, min(limit, max_sessions))
        return SessionsResponse(sessions=found)

    @app.get(
        "/v1/sessions/{session_id:session_id}/decisions",
        response_model=DecisionsResponse,
        responses=_READ_ERRORS,
    )
    async def decisions(
        session_id: SessionId,
        authorization: Authorization = None,
        limit: Limit = 100_000,
    ) -> DecisionsResponse:
        """The session's newest decisions (at most ``limit``), oldest first; empty for an unknown session."""
        tenant = core.authenticate(authorization)
        found = await inspector().history.decisions(tenant, session_id, min(limit, max_decisions))
        return DecisionsResponse(session_id=session_id, decisions=found)

    @app.get(
        "/v1/sessions/{session_id:session_id}/frames/{seq}",
        response_class=Response,
        responses=_FRAME_RESPONSES,
    )
    async def frame(session_id: SessionId, seq: Seq, authorization: Authorization = None) -> Response:
        """The frame step ``seq`` carried, as it was sent (while it is among the session's last frames)."""
        tenant = core.authenticate(authorization)
        stored = await inspector().history.frame(tenant, session_id, seq)
        if stored is None or stored.image is None:
            why = "over the frame size cap" if stored is not None else "not kept (or never sent)"
            raise NotFound(f"session {session_id!r}: the frame of seq {seq} is {why}")
        return Response(
            stored.image,
            media_type=stored.overlay.media_type,
            headers={"cache-control": "private, max-age=60"},
        )

    @app.get(
        "/v1/sessions/{session_id:session_id}/frames/{seq}/overlay",
        response_model=FrameOverlay,
        responses=_READ_ERRORS,
    )
    async def overlay(session_id: SessionId, seq: Seq, authorization: Authorization = None) -> FrameOverlay:
        """What is drawn over the frame: boxes (frame pixels), classes, regions, traffic lights and colours."""
        tenant = core.authenticate(authorization)
        stored = await inspector().history.frame(tenant, session_id, seq)
        if stored is None:
            raise NotFound(f"session {session_id!r}: no frame kept for seq {seq}")
        return stored.overlay

    # Not in the OpenAPI description: a stream that never ends is no schema-testable operation.
    @app.get("/v1/sessions/{session_id:session_id}/events", include_in_schema=False)
    async def events(session_id: SessionId, authorization: Authorization = None) -> StreamingResponse:
        """Server-sent events: ``event: decision`` (data: the history entry, id: its seq) for each new
        decision; ``event: lagged`` when this viewer fell behind and dropped some (re-read the history);
        a comment line as a keep-alive."""
        tenant = core.authenticate(authorization)
        live = inspector()

        async def stream() -> AsyncIterator[str]:
            async with live.subscribe(tenant, session_id) as sub:
                yield "retry: 2000\n: connected\n\n"
                while True:
                    entry = await sub.next(live.heartbeat_s)
                    if sub.lagged:
                        sub.lagged = False
                        yield "event: lagged\ndata: {}\n\n"
                    if entry is None:
                        yield ": keep-alive\n\n"
                        continue
                    yield f"id: {entry.seq}\nevent: decision\ndata: {entry_json(entry)}\n\n"

        return StreamingResponse(
            stream(),
            media_type="text/event-stream",
            headers={"cache-control": "no-store", "x-accel-buffering": "no"},
        )

    # --- the web UI ------------------------------------------------------------------------------------
    auth_on = not core.auth.disabled

    @app.get("/ui", response_class=HTMLResponse, include_in_schema=False)
    async def ui_sessions() -> HTMLResponse:
        return _page("Sessions", auth_on, None)

    @app.get("/ui/sessions/{session_id:session_id}", response_class=HTMLResponse, include_in_schema=False)
    async def ui_session(session_id: SessionId) -> HTMLResponse:
        return _page(session_id, auth_on, session_id)

    @app.get("/ui/static/{name}", include_in_schema=False)
    async def ui_static(name: str) -> Response:
        if name not in _STATIC:
            raise NotFound(f"no such file: {name}")
        body = resources.files("services.gateway").joinpath("ui", name).read_bytes()
        return Response(body, media_type=_STATIC[name], headers={"cache-control": "no-cache"})


def _page(title: str, auth_on: bool, session_id: str | None) -> HTMLResponse:
    """The page shell: the data is fetched by inspector.js with the API key (sessionStorage)."""
    e = html.escape
    crumbs = '<a href="/ui">Sessions</a>' + (f" › <span>{e(session_id)}</span>" if session_id else "")
    if session_id is None:
        body = """
<section class="card"><h2>Recent sessions</h2>
<p class="hint">Sessions of your tenant, most recently active first. Counts cover the decisions kept.</p>
<table id="sessions" class="grid"><thead><tr><th>session</th><th>steps</th><th>violations</th>
<th>revisions</th><th>fallbacks</th><th>degraded</th><th>last seq</th><th>last activity</th></tr></thead>
<tbody></tbody></table><p id="empty" class="hint" hidden>No sessions yet.</p></section>"""
    else:
        body = """
<section id="summary" class="chips"></section>
<div class="panels">
<section class="card"><h2>Ẑ<sub>t</sub> over time</h2>
<p class="hint">Marginal probability of each constraint that was ever active; dashed line: activation threshold 0.5.</p>
<div id="chart"></div></section>
<section class="card" id="frame-card" hidden><h2>Frame <span id="frame-title"></span></h2>
<canvas id="frame-canvas" width="640" height="360"></canvas><div id="frame-legend" class="legend"></div></section>
</div>
<section class="card"><h2>Timeline <span class="hint">(newest first)</span></h2>
<table id="timeline" class="grid"><thead><tr><th>seq</th><th>time</th><th>proposed (base)</th><th>final</th>
<th>δ<sub>t</sub></th><th>violated constraints (p) · because</th><th>prompt</th><th>strategy</th>
<th>latency ms</th><th>frame</th></tr></thead><tbody></tbody></table>
<p id="empty" class="hint" hidden>No decisions kept for this session.</p></section>"""
    session_attr = "" if session_id is None else f' data-session="{e(session_id, quote=True)}"'
    text = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>{e(title)} · GuardAD inspector</title><link rel="icon" href="data:,"><link rel="stylesheet" href="/ui/static/inspector.css"></head>
<body data-auth="{"required" if auth_on else "off"}"{session_attr}>
<header><h1>GuardAD <span>decision inspector</span></h1><nav>{crumbs}</nav>
<span id="live" class="live" hidden>● live</span><button id="logout" type="button" hidden>forget key</button></header>
<main>
<form id="login" class="card" hidden><label>API key <input id="key" type="password" autocomplete="off"
 required></label> <button type="submit">Open</button>
<p class="hint">Kept in this tab only (sessionStorage) and sent as a Bearer header.</p>
<p id="login-error" class="error" hidden></p></form>
<p id="error" class="error" hidden></p>
<div id="content">{body}</div>
</main><script src="/ui/static/inspector.js"></script></body></html>"""
    return HTMLResponse(text, headers={"content-security-policy": _CSP, "cache-control": "no-store"})
