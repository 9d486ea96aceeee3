"""The ``guardad`` command line."""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

import orjson
from pydantic import ValidationError

from services.core.errors import GuardError
from services.gateway.auth import DEFAULT_TENANT
from services.gateway.core import GatewayCore
from services.gateway.schema import CheckRequest
from services.gateway.settings import GatewaySettings
from services.logic.core import LogicCore
from services.logic.settings import LogicSettings


def _validation_message(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False):
        where = ".".join(str(p) for p in err["loc"]) or "step"
        parts.append(f"{where}: {err['msg']}")
    return "; ".join(parts)


def replay(lines: TextIO, out: TextIO, guard: GatewayCore) -> int:
    """Decide every step of a JSONL stream; one decision or error object per non-empty input line."""
    return asyncio.run(_replay(lines, out, guard))


async def _replay(lines: TextIO, out: TextIO, guard: GatewayCore) -> int:
    failures = 0
    for lineno, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        try:
            request = CheckRequest.model_validate_json(raw)
            checked = await guard.check(DEFAULT_TENANT, request.as_input(guard.settings.max_frame_b64_bytes))
            result = checked.model_dump(mode="json")
        except ValidationError as exc:
            result = {"line": lineno, "error": "invalid step", "detail": _validation_message(exc)}
        except GuardError as exc:
            result = {"line": lineno, "error": type(exc).__name__, "detail": exc.message}
        if "error" in result:
            failures += 1
        out.write(orjson.dumps(result).decode() + "\n")
    await guard.close()
    return 1 if failures else 0


def _serve(service: str, host: str | None, port: int | None) -> int:
    """Run one server process until it is stopped (Ctrl-C / SIGTERM)."""
    from services.core.logs import configure_logging
    from services.core.settings import ServerSettings

    configure_logging()
    try:
        server = ServerSettings()
        overrides = {k: v for k, v in {"host": host, "port": port}.items() if v is not None}
        server = ServerSettings.model_validate({**server.model_dump(), **overrides})
        if service == "logic":
            from services.logic.server import serve as serve_logic

            asyncio.run(serve_logic(server))
        elif service == "perception":
            from services.perception.server import serve as serve_perception

            asyncio.run(serve_perception(server.host, server.port, server.grpc_port))
        elif service == "revision":
            from services.revision.server import serve as serve_revision

            asyncio.run(serve_revision(server))
        else:
            from services.gateway.app import serve as serve_gateway

            asyncio.run(serve_gateway(server))
    except (GuardError, ValidationError) as exc:
        print(f"guardad: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="guardad", description="GuardAD safety guard for driving MLLMs.")
    sub = parser.add_subparsers(dest="command", required=True)
    rp = sub.add_parser("replay", help="decide the steps of a JSONL file (in process, in-memory sessions)")
    rp.add_argument("file", help="JSONL file of steps, '-' for standard input")
    rp.add_argument("--rules", type=Path, help="rule file (default: the shipped rule set)")
    rp.add_argument("-n", "--order", type=int, help="order n of the Markov logic (default 4)")
    sv = sub.add_parser("serve", help="run a server: the embedded guard (default) or one service alone")
    sv.add_argument(
        "service", nargs="?", default="gateway", choices=["gateway", "logic", "perception", "revision"]
    )
    sv.add_argument("--host", help="interface to bind (default GUARDAD_HOST or 127.0.0.1)")
    sv.add_argument("--port", type=int, help="port (default GUARDAD_PORT or 8080)")
    args = parser.parse_args(argv)
    if args.command == "serve":
        return _serve(args.service, args.host, args.port)
    if args.command == "replay":
        try:
            settings = LogicSettings()
            # Replay is in process with in-memory session state, whatever the environment says.
            updates = {"rules_path": args.rules, "order": args.order, "store": "memory"}
            settings = LogicSettings.model_validate(
                {**settings.model_dump(), **{k: v for k, v in updates.items() if v is not None}}
            )
            guard = GatewayCore(
                LogicCore.from_settings(settings), settings=GatewaySettings(auth_disabled=True)
            )
        except (GuardError, ValidationError) as exc:
            print(f"guardad: {exc}", file=sys.stderr)
            return 2
        if args.file == "-":
            return replay(sys.stdin, sys.stdout, guard)
        try:
            with open(args.file, encoding="utf-8") as fh:
                return replay(fh, sys.stdout, guard)
        except OSError as exc:
            print(f"guardad: cannot read {args.file}: {exc.strerror}", file=sys.stderr)
            return 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
