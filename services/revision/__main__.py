"""``python -m services.revision [--host H] [--port P]``: the revision service alone, REST on GUARDAD_PORT and
gRPC on GUARDAD_GRPC_PORT, one core configured by the GUARDAD_REVISION_* settings."""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Sequence

from pydantic import ValidationError


def main(argv: Sequence[str] | None = None) -> int:
    from services.core.settings import ServerSettings
    from services.revision.server import serve

    parser = argparse.ArgumentParser(prog="python -m services.revision", description=__doc__)
    parser.add_argument("--host", help="interface to bind (default GUARDAD_HOST or 127.0.0.1)")
    parser.add_argument("--port", type=int, help="HTTP port (default GUARDAD_PORT or 8080)")
    args = parser.parse_args(argv)
    try:
        server = ServerSettings()
        overrides = {k: v for k, v in {"host": args.host, "port": args.port}.items() if v is not None}
        server = ServerSettings.model_validate({**server.model_dump(), **overrides})
    except ValidationError as exc:
        print(f"guardad revision: {exc}", file=sys.stderr)
        return 2
    asyncio.run(serve(server))
    return 0


if __name__ == "__main__":
    sys.exit(main())
