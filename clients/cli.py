"""The ``guardad`` command line: serve, check, replay (in process or against a server), rules check, eval."""

from __future__ import annotations

import argparse
import asyncio
import base64
import sys
from collections.abc import Awaitable, Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

import orjson
from pydantic import ValidationError

from services.core.errors import GuardError
from services.gateway.auth import DEFAULT_TENANT
from services.gateway.core import GatewayCore
from services.gateway.schema import CheckRequest
from services.gateway.settings import GatewaySettings
from services.logic.engine import SafetyLogic
from services.logic.settings import LogicSettings

# One step in, its decision out as the API's JSON object: the in-process gateway, or a server through the client
# (guardad_client, whose answers are its own dataclasses: the JSON object is what both have in common).
Decide = Callable[[CheckRequest], Awaitable[dict[str, Any]]]


def _validation_message(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False):
        where = ".".join(str(p) for p in err["loc"]) or "step"
        parts.append(f"{where}: {err['msg']}")
    return "; ".join(parts)


def in_process(guard: GatewayCore) -> Decide:
    async def decide(request: CheckRequest) -> dict[str, Any]:
        decision = await guard.check(DEFAULT_TENANT, request.as_input(guard.settings.max_frame_b64_bytes))
        return decision.model_dump(mode="json")

    return decide


def replay(lines: TextIO, out: TextIO, guard: GatewayCore) -> int:
    """Decide every step of a JSONL stream in process; one decision or error object per non-empty line."""

    async def run() -> int:
        try:
            return await replay_with(lines, out, in_process(guard))
        finally:
            await guard.close()

    return asyncio.run(run())


async def replay_with(lines: TextIO, out: TextIO, decide: Decide) -> int:
    failures = 0
    for lineno, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        try:
            result = await decide(CheckRequest.model_validate_json(raw))
        except ValidationError as exc:
            result = {"line": lineno, "error": "invalid step", "detail": _validation_message(exc)}
        except GuardError as exc:
            result = {"line": lineno, "error": type(exc).__name__, "detail": exc.message}
        if "error" in result:
            failures += 1
        out.write(orjson.dumps(result).decode() + "\n")
    return 1 if failures else 0


async def local_gateway(rules: Path | None, order: int | None, *, perception: bool) -> GatewayCore:
    """The guard ``guardad serve`` runs, built by the same function from the same settings (the environment's
    GUARDAD_* variables), except: session state in memory whatever GUARDAD_LOGIC_STORE says (one command, one
    process), auth off, and in-process perception only where ``perception`` asks for it (a step with a frame:
    its detector model is loaded then, and only then)."""
    from services.gateway.app import build_gateway
    from services.revision.settings import RevisionSettings

    updates = {"rules_path": rules, "order": order, "store": "memory"}
    logic = LogicSettings.model_validate(
        {**LogicSettings().model_dump(), **{k: v for k, v in updates.items() if v is not None}}
    )
    gateway = GatewaySettings.model_validate(
        {**GatewaySettings().model_dump(), "auth_disabled": True, "perception": perception}
    )
    return await build_gateway(gateway, logic, RevisionSettings())


async def _remote(args: argparse.Namespace, work: Callable[[Decide], Awaitable[int]]) -> int:
    from guardad_client import AsyncGuardClient

    transport = "grpc" if args.grpc else "rest"
    async with AsyncGuardClient(
        args.url or "http://127.0.0.1:8080",
        api_key=args.api_key,
        transport=transport,
        grpc_target=args.grpc or "127.0.0.1:50051",
        timeout_s=args.timeout,
        tls_ca_file=args.ca_file,
        tls_cert_file=args.cert_file,
        tls_key_file=args.key_file,
        grpc_tls=True if args.tls else None,
    ) as client:

        async def decide(request: CheckRequest) -> dict[str, Any]:
            # The validated request, frame and options included, in the REST body's shape the client takes.
            return (await client.check(request)).to_dict()

        return await work(decide)


def _serve(
    service: str,
    host: str | None,
    port: int | None,
    workers: int | None = None,
    grpc_port: int | None = None,
) -> int:
    """Run one server process until it is stopped (Ctrl-C / SIGTERM)."""
    from services.core.logs import configure_logging
    from services.core.settings import ServerSettings

    configure_logging()
    try:
        server = ServerSettings()
        given = {"host": host, "port": port, "grpc_port": grpc_port, "workers": workers}
        overrides = {k: v for k, v in given.items() if v is not None}
        server = ServerSettings.model_validate({**server.model_dump(), **overrides})
        from services.core.workers import Serve, check_workers, run_workers

        serve: Serve
        if service == "logic":
            from services.logic.server import serve as serve_logic

            check_workers(server, LogicSettings().store == "redis", " (GUARDAD_LOGIC_STORE=redis)")
            serve = serve_logic
        elif service == "perception":
            from services.perception.server import serve_settings as serve_perception

            serve = serve_perception
        elif service == "revision":
            from services.revision.server import serve as serve_revision

            serve = serve_revision
        else:  # gateway / all: the gateway, with every part in process unless a *_TARGET names a remote one
            from services.gateway.app import serve as serve_gateway
            from services.gateway.app import state_is_shared

            check_workers(
                server,
                state_is_shared(),
                " (GUARDAD_LOGIC_STORE=redis or a remote logic service, and an inspector history in Redis or off)",
            )
            serve = serve_gateway
        return run_workers(server, serve)
    except (GuardError, ValidationError) as exc:
        print(f"guardad: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    return 0


def _add_remote_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--url", help="a guard server's REST base URL (default: decide in process)")
    p.add_argument("--grpc", metavar="HOST:PORT", help="a guard server's gRPC address (instead of --url)")
    p.add_argument("--api-key", help="API key for the server (Authorization: Bearer)")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds per request to a server")
    p.add_argument(
        "--tls", action="store_true", help="gRPC over TLS (implied by an https --url or a TLS file)"
    )
    p.add_argument(
        "--ca-file", help="PEM CA the server's certificate is verified against (default: the system's)"
    )
    p.add_argument("--cert-file", help="PEM client certificate, for a server that requires mutual TLS")
    p.add_argument("--key-file", help="PEM key of --cert-file")


def _check(args: argparse.Namespace) -> int:
    try:
        raw = sys.stdin.read() if args.step == "-" else Path(args.step).read_text(encoding="utf-8")
        body = orjson.loads(raw)
        if args.frame is not None and isinstance(body, dict):
            key = "png_b64" if args.frame.lower().endswith(".png") else "jpeg_b64"
            body["frame"] = {key: base64.b64encode(Path(args.frame).read_bytes()).decode()}
        request = CheckRequest.model_validate(body)
    except orjson.JSONDecodeError as exc:
        print(f"guardad: the step is not JSON: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"guardad: cannot read {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    except ValidationError as exc:
        print(f"guardad: invalid step: {_validation_message(exc)}", file=sys.stderr)
        return 2

    async def work(decide: Decide) -> int:
        try:
            decision = await decide(request)
        except GuardError as exc:
            print(f"guardad: {type(exc).__name__}: {exc.message}", file=sys.stderr)
            return 1
        print(orjson.dumps(decision, option=orjson.OPT_INDENT_2).decode())
        return 0

    if args.url or args.grpc:
        return asyncio.run(_remote(args, work))

    async def local() -> int:
        try:
            guard = await local_gateway(None, None, perception=request.frame is not None)
        except GuardError as exc:
            print(f"guardad: {type(exc).__name__}: {exc.message}", file=sys.stderr)
            return 1
        try:
            return await work(in_process(guard))
        finally:
            await guard.close()

    return asyncio.run(local())


def _replay(args: argparse.Namespace) -> int:
    def run(fh: TextIO) -> int:
        if args.url or args.grpc:
            return asyncio.run(_remote(args, lambda decide: replay_with(fh, sys.stdout, decide)))

        async def local() -> int:
            # Replayed logs are decided from their detections: steps with frames need a server (--url).
            guard = await local_gateway(args.rules, args.order, perception=False)
            try:
                return await replay_with(fh, sys.stdout, in_process(guard))
            finally:
                await guard.close()

        return asyncio.run(local())

    try:
        if args.file == "-":
            return run(sys.stdin)
        with open(args.file, encoding="utf-8") as fh:
            return run(fh)
    except OSError as exc:
        print(f"guardad: cannot read {args.file}: {exc.strerror}", file=sys.stderr)
        return 2
    except (GuardError, ValidationError) as exc:
        print(f"guardad: {exc}", file=sys.stderr)
        return 2


def _rules_check(args: argparse.Namespace) -> int:
    """Validate a rule file offline, exactly as a server loads it (at start and on a reload), under the
    limits the environment sets (GUARDAD_LOGIC_MAX_RULES_BYTES, ..._MAX_FORMULAS): the same errors."""
    try:
        logic = SafetyLogic.from_file(Path(args.file), LogicSettings())
    except GuardError as exc:
        print(f"guardad: {type(exc).__name__}: {exc.message}", file=sys.stderr)
        return 1
    except ValidationError as exc:
        print(f"guardad: invalid settings: {exc}", file=sys.stderr)
        return 2
    info = logic.describe()
    if args.json:
        print(orjson.dumps(info.model_dump(mode="json"), option=orjson.OPT_INDENT_2).decode())
    else:
        hard = sum(c.hard for c in info.constraints)
        print(
            f"{args.file}: ok, rules_version {info.version}: {len(info.constraints)} constraints ({hard} hard), "
            f"{len(info.formulas)} formulas"
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list[:1] == ["eval"]:  # its own parser (services/eval/cli.py): options pass through untouched
        from services.eval.cli import main as eval_main

        return eval_main(args_list[1:])
    parser = argparse.ArgumentParser(prog="guardad", description="GuardAD safety guard for driving MLLMs.")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser(
        "eval", help="closed-loop evaluation in highway-env and SUMO (guardad eval --help)", add_help=False
    )
    rp = sub.add_parser("replay", help="decide the steps of a JSONL file, in process or against a server")
    rp.add_argument("file", help="JSONL file of steps, '-' for standard input")
    rp.add_argument("--rules", type=Path, help="rule file, in process (default: the shipped rule set)")
    rp.add_argument("-n", "--order", type=int, help="order n of the Markov logic, in process (default 4)")
    _add_remote_options(rp)
    ck = sub.add_parser("check", help="decide one step (a JSON file or '-'), in process or against a server")
    ck.add_argument("step", help="JSON file of one step, '-' for standard input")
    ck.add_argument("--frame", help="a JPEG or PNG frame to send with the step")
    _add_remote_options(ck)
    rules = sub.add_parser("rules", help="rule files: check one offline").add_subparsers(
        dest="rules_command", required=True
    )
    rc = rules.add_parser("check", help="validate a rule file as a server would (exit 1 with its error)")
    rc.add_argument("file", help="the rule file (.mln)")
    rc.add_argument("--json", action="store_true", help="print the rule set as GET /v1/rules lists it")
    sv = sub.add_parser("serve", help="run a server: the embedded guard (default) or one service alone")
    sv.add_argument(
        "service", nargs="?", default="gateway", choices=["gateway", "all", "logic", "perception", "revision"]
    )
    sv.add_argument("--host", help="interface to bind (default GUARDAD_HOST or 127.0.0.1)")
    sv.add_argument("--port", type=int, help="HTTP port (default GUARDAD_PORT or 8080)")
    sv.add_argument("--grpc-port", type=int, help="gRPC port (default GUARDAD_GRPC_PORT or 50051)")
    sv.add_argument(
        "--workers", type=int, help="server processes sharing the ports (default GUARDAD_WORKERS or 1)"
    )
    args = parser.parse_args(args_list)
    if args.command == "serve":
        return _serve(args.service, args.host, args.port, args.workers, args.grpc_port)
    if args.command == "check":
        return _check(args)
    if args.command == "rules":
        return _rules_check(args)
    return _replay(args)


if __name__ == "__main__":
    sys.exit(main())
