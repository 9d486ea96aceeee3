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

from services.core.domain import Step
from services.core.errors import GuardError
from services.gateway.core import GatewayCore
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
            step = Step.model_validate_json(raw)
            result = (await guard.check(step)).model_dump(mode="json")
        except ValidationError as exc:
            result = {"line": lineno, "error": "invalid step", "detail": _validation_message(exc)}
        except GuardError as exc:
            result = {"line": lineno, "error": type(exc).__name__, "detail": exc.message}
        if "error" in result:
            failures += 1
        out.write(orjson.dumps(result).decode() + "\n")
    await guard.close()
    return 1 if failures else 0


def _serve(host: str | None, port: int | None) -> int:
    import uvicorn

    from services.core.settings import ServerSettings
    from services.gateway.rest import create_app

    server = ServerSettings()
    server = ServerSettings.model_validate(
        {**server.model_dump(), **{k: v for k, v in {"host": host, "port": port}.items() if v is not None}}
    )
    try:
        guard = GatewayCore(LogicCore.from_settings(LogicSettings()))
    except (GuardError, ValidationError) as exc:
        print(f"guardad: {exc}", file=sys.stderr)
        return 2
    uvicorn.run(create_app(server, guard), host=server.host, port=server.port, log_level="info")
    return 0


def _serve_logic(host: str | None, port: int | None) -> int:
    """The logic-state service alone: REST on GUARDAD_PORT and gRPC on GUARDAD_GRPC_PORT, one core."""
    import uvicorn

    from services.core.settings import ServerSettings
    from services.logic.grpc_service import create_grpc_server
    from services.logic.rest import create_app as create_logic_app

    server = ServerSettings()
    server = ServerSettings.model_validate(
        {**server.model_dump(), **{k: v for k, v in {"host": host, "port": port}.items() if v is not None}}
    )
    try:
        core = LogicCore.from_settings(LogicSettings())
    except (GuardError, ValidationError) as exc:
        print(f"guardad: {exc}", file=sys.stderr)
        return 2

    async def run() -> None:
        grpc_server, grpc_port = create_grpc_server(core, f"{server.host}:{server.grpc_port}")
        await grpc_server.start()
        print(f"guardad logic: gRPC on {server.host}:{grpc_port}", file=sys.stderr, flush=True)
        rest = uvicorn.Server(
            uvicorn.Config(
                create_logic_app(server, core), host=server.host, port=server.port, log_level="info"
            )
        )
        try:
            await rest.serve()
        finally:
            await grpc_server.stop(1.0)
            await core.close()

    asyncio.run(run())
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="guardad", description="GuardAD safety guard for driving MLLMs.")
    sub = parser.add_subparsers(dest="command", required=True)
    rp = sub.add_parser("replay", help="decide the steps of a JSONL file (in process, in-memory sessions)")
    rp.add_argument("file", help="JSONL file of steps, '-' for standard input")
    rp.add_argument("--rules", type=Path, help="rule file (default: the shipped rule set)")
    rp.add_argument("-n", "--order", type=int, help="order n of the Markov logic (default 4)")
    sv = sub.add_parser("serve", help="run a server: the embedded guard (default) or the logic-state service")
    sv.add_argument("service", nargs="?", default="gateway", choices=["gateway", "logic"])
    sv.add_argument("--host", help="interface to bind (default GUARDAD_HOST or 127.0.0.1)")
    sv.add_argument("--port", type=int, help="port (default GUARDAD_PORT or 8080)")
    args = parser.parse_args(argv)
    if args.command == "serve":
        if args.service == "logic":
            return _serve_logic(args.host, args.port)
        return _serve(args.host, args.port)
    if args.command == "replay":
        try:
            settings = LogicSettings()
            # Replay is in process with in-memory session state, whatever the environment says.
            updates = {"rules_path": args.rules, "order": args.order, "store": "memory"}
            settings = LogicSettings.model_validate(
                {**settings.model_dump(), **{k: v for k, v in updates.items() if v is not None}}
            )
            guard = GatewayCore(LogicCore.from_settings(settings))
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
