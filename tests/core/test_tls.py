"""TLS on real servers (uvicorn HTTPS and grpc.aio, the building blocks ``guardad serve`` runs) with
certificates made at run time: a plaintext client and a client trusting another CA are refused, the right one
is answered, over REST and gRPC; mutual TLS refuses a client without a certificate the client CA signed; the
certificate and the client CA are reloaded from their files without a restart; the gateway reaches a logic
service that requires mutual TLS."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import ssl
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import grpc
import grpc.aio
import httpx
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from pydantic import ValidationError

from guardad_client import AsyncGuardClient
from services.core.errors import InvalidInput, NotReady
from services.core.server import rest_server
from services.core.settings import ServerSettings
from services.core.tls import ClientTls, ServerTls
from services.gateway.grpc_service import create_grpc_server
from services.gateway.rest import create_app
from services.gateway.settings import GatewaySettings
from services.logic.client import GrpcLogicClient
from services.logic.core import LogicCore
from services.logic.grpc_service import create_grpc_server as create_logic_grpc_server
from services.logic.metrics import LogicMetrics
from services.logic.settings import LogicSettings
from tests.gateway.conftest import KEYS, make_core
from tests.redis_server import free_port
from tests.tls_certs import Authority, Pem

STEP = {"session_id": "tls", "seq": 1, "timestamp": 0.0, "action": {"text": "keep going"}}


@dataclass
class Pki:
    ca: Authority  # signs the server's certificate and the good client's
    other: Authority  # a CA nobody trusts
    live: Pem  # the files the server reads (replaced by the reload tests)
    client: Pem
    stranger: Pem  # a client certificate the other CA signed


@pytest.fixture
def pki(tmp_path: Path) -> Pki:
    ca, other = Authority(tmp_path / "ca", "guardad"), Authority(tmp_path / "other", "other")
    server = ca.issue("server")
    live = Pem(tmp_path / "server.pem", tmp_path / "server.key")
    shutil.copy(server.cert, live.cert)
    shutil.copy(server.key, live.key)
    return Pki(ca, other, live, ca.issue("gateway", client=True), other.issue("gateway", client=True))


@dataclass
class Served:
    url: str
    grpc_target: str
    tls: ServerTls


@pytest.fixture
async def serve() -> AsyncIterator[Callable[[ServerTls], object]]:
    """Start the gateway's REST app (uvicorn) and gRPC server on free ports with the given TLS."""
    stops: list[Callable[[], object]] = []

    async def start(tls: ServerTls) -> Served:
        core = make_core()
        server = ServerSettings(port=free_port())
        rest = rest_server(create_app(server, core), server, tls)
        rest.config.log_level = "warning"
        task = asyncio.create_task(rest.serve())
        grpc_server, grpc_port = create_grpc_server(core, "127.0.0.1:0", tls.grpc_credentials())
        await grpc_server.start()
        while not rest.started:
            await asyncio.sleep(0.01)

        async def stop() -> None:
            rest.should_exit = True
            await task
            await grpc_server.stop(0)
            await core.close()

        stops.append(stop)
        return Served(f"https://127.0.0.1:{server.port}", f"127.0.0.1:{grpc_port}", tls)

    yield start
    for stop in stops:
        await stop()  # type: ignore[misc]


def client(served: Served, transport: str, ca: Path | None, pem: Pem | None = None) -> AsyncGuardClient:
    return AsyncGuardClient(
        served.url,
        api_key=KEYS["acme"],
        transport=transport,  # type: ignore[arg-type]
        grpc_target=served.grpc_target,
        tls_ca_file=str(ca) if ca else None,
        tls_cert_file=str(pem.cert) if pem else None,
        tls_key_file=str(pem.key) if pem else None,
        retries=0,
        timeout_s=3.0,
    )


async def answered(served: Served, transport: str, ca: Path, pem: Pem | None = None, seq: int = 1) -> bool:
    async with client(served, transport, ca, pem) as guard:
        decision = await guard.check({**STEP, "session_id": f"{transport}-{seq}", "seq": seq})
    return not decision.violation


async def refused(served: Served, transport: str, ca: Path, pem: Pem | None = None) -> bool:
    async with client(served, transport, ca, pem) as guard:
        try:
            await guard.check(STEP)
        except NotReady:  # the client's reading of a failed connection / UNAVAILABLE
            return True
    return False


async def plaintext_refused(served: Served) -> None:
    http = served.url.replace("https://", "http://")
    async with httpx.AsyncClient(timeout=3.0) as plain:
        with pytest.raises(httpx.TransportError):
            await plain.get(f"{http}/health/live")
    async with grpc.aio.insecure_channel(served.grpc_target) as channel:
        with pytest.raises(grpc.aio.AioRpcError) as info:
            await health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=3.0)  # type: ignore[attr-defined]
        assert info.value.code() == grpc.StatusCode.UNAVAILABLE


@pytest.mark.parametrize("transport", ["rest", "grpc"])
async def test_tls_refuses_plaintext_and_a_wrong_ca_and_answers_the_right_one(
    pki: Pki, serve: Callable[[ServerTls], object], transport: str
) -> None:
    served: Served = await serve(ServerTls(pki.live.cert, pki.live.key))  # type: ignore[misc]
    await plaintext_refused(served)
    assert await refused(served, transport, pki.other.cert_file)  # the server's certificate is not trusted
    async with httpx.AsyncClient(verify=ssl.create_default_context(cafile=pki.other.cert_file)) as wrong:
        with pytest.raises(httpx.ConnectError, match="CERTIFICATE_VERIFY_FAILED"):
            await wrong.get(f"{served.url}/health/live")
    assert await answered(served, transport, pki.ca.cert_file)
    # Without a client CA, a client certificate is not asked for: presenting one changes nothing.
    assert await answered(served, transport, pki.ca.cert_file, pki.client, seq=2)


@pytest.mark.parametrize("transport", ["rest", "grpc"])
async def test_mutual_tls_requires_a_client_certificate_the_client_ca_signed(
    pki: Pki, serve: Callable[[ServerTls], object], transport: str
) -> None:
    served: Served = await serve(ServerTls(pki.live.cert, pki.live.key, pki.ca.cert_file))  # type: ignore[misc]
    await plaintext_refused(served)
    assert await refused(served, transport, pki.ca.cert_file)  # no client certificate
    assert await refused(served, transport, pki.ca.cert_file, pki.stranger)  # one the CA did not sign
    assert await refused(served, transport, pki.other.cert_file, pki.client)  # the server is not trusted
    assert await answered(served, transport, pki.ca.cert_file, pki.client)


def replace(src: Path, dst: Path) -> None:
    """Write ``dst`` anew the way a secret rotation does (a new file moved into place)."""
    tmp = dst.with_suffix(".new")
    shutil.copy(src, tmp)
    tmp.replace(dst)


@pytest.mark.parametrize("transport", ["rest", "grpc"])
async def test_certificate_and_client_ca_reload_without_a_restart(
    pki: Pki, serve: Callable[[ServerTls], object], tmp_path: Path, transport: str
) -> None:
    client_ca = tmp_path / "client-ca.pem"
    shutil.copy(pki.ca.cert_file, client_ca)
    tls = ServerTls(pki.live.cert, pki.live.key, client_ca, reload_check_s=0.0)
    served: Served = await serve(tls)  # type: ignore[misc]
    assert await answered(served, transport, pki.ca.cert_file, pki.client)
    assert await refused(served, transport, pki.other.cert_file, pki.stranger)

    # Rotate to the other CA: a new server certificate and a new client CA, files replaced in place.
    rotated = pki.other.issue("server")
    replace(rotated.cert, pki.live.cert)
    replace(rotated.key, pki.live.key)
    replace(pki.other.cert_file, client_ca)
    assert await answered(served, transport, pki.other.cert_file, pki.stranger, seq=2)
    assert await refused(served, transport, pki.ca.cert_file, pki.client)  # the old CA: server not trusted
    assert await refused(served, transport, pki.other.cert_file, pki.client)  # old client CA: not accepted
    assert tls.reloads >= 1

    # A bad file (a key that does not match, a half-written certificate) is not loaded: the old set serves on.
    reloads = tls.reloads
    replace(pki.client.key, pki.live.key)
    assert await answered(served, transport, pki.other.cert_file, pki.stranger, seq=3)
    pki.live.cert.write_bytes(rotated.cert.read_bytes()[:100])
    assert await answered(served, transport, pki.other.cert_file, pki.stranger, seq=4)
    assert tls.reloads == reloads


async def test_the_gateway_reaches_a_logic_service_that_requires_mutual_tls(pki: Pki) -> None:
    metrics = LogicMetrics()
    core = LogicCore.from_settings(LogicSettings(store="memory"), metrics=metrics)
    tls = ServerTls(pki.live.cert, pki.live.key, pki.ca.cert_file)
    server, port = create_logic_grpc_server(core, "127.0.0.1:0", tls.grpc_credentials())
    await server.start()
    try:
        gateway = GatewaySettings(
            logic_target=f"127.0.0.1:{port}",
            tls_ca_file=pki.ca.cert_file,
            tls_cert_file=pki.client.cert,
            tls_key_file=pki.client.key,
        )
        good = GrpcLogicClient(gateway.logic_target, timeout_s=3.0, tls=gateway.client_tls())
        anonymous = GrpcLogicClient(gateway.logic_target, timeout_s=3.0, tls=ClientTls(pki.ca.cert_file))
        plain = GrpcLogicClient(gateway.logic_target, timeout_s=3.0)
        try:
            assert await good.ready()
            assert (await good.rules()).version
            assert not await anonymous.ready() and not await plain.ready()
        finally:
            for c in (good, anonymous, plain):
                await c.close()
    finally:
        await server.stop(0)
        await core.close()


async def test_the_gateways_client_certificate_reloads_without_a_restart(pki: Pki, tmp_path: Path) -> None:
    core = LogicCore.from_settings(LogicSettings(store="memory"))
    tls = ServerTls(pki.live.cert, pki.live.key, pki.ca.cert_file)  # mutual TLS: the CA must sign the client
    server, port = create_logic_grpc_server(core, "127.0.0.1:0", tls.grpc_credentials())
    await server.start()
    own = Pem(tmp_path / "gateway.pem", tmp_path / "gateway.key")  # the files the gateway reads
    shutil.copy(pki.stranger.cert, own.cert)  # to begin with, a certificate the other CA signed
    shutil.copy(pki.stranger.key, own.key)
    gateway = GatewaySettings(
        logic_target=f"127.0.0.1:{port}",
        tls_ca_file=pki.ca.cert_file,
        tls_cert_file=own.cert,
        tls_key_file=own.key,
        tls_reload_check_s=0.0,
    )
    client = GrpcLogicClient(gateway.logic_target, timeout_s=3.0, tls=gateway.client_tls())
    try:
        assert not await client.ready()  # refused in the handshake
        # The renewed certificate (a rotated Secret): the same client, no restart, is now answered.
        replace(pki.client.cert, own.cert)
        replace(pki.client.key, own.key)
        assert await client.ready()
        assert (await client.rules()).version
        # A set that does not load (a key that does not match the certificate) is not taken: the old one stays.
        replace(pki.stranger.key, own.key)
        assert await client.ready()
        assert (await client.rules()).version
    finally:
        await client.close()
        await server.stop(0)
        await core.close()


def test_tls_settings_are_checked(pki: Pki, tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="set together"):
        ServerSettings(tls_cert_file=pki.live.cert)
    with pytest.raises(ValidationError, match="needs GUARDAD_TLS_CERT_FILE"):
        ServerSettings(tls_client_ca_file=pki.ca.cert_file)
    with pytest.raises(ValidationError, match="needs GUARDAD_GATEWAY_TLS_CA_FILE"):
        GatewaySettings(tls_cert_file=pki.client.cert, tls_key_file=pki.client.key)
    assert ServerTls.from_settings(ServerSettings()) is None
    assert GatewaySettings().client_tls() is None
    with pytest.raises(InvalidInput, match="TLS: cannot load"):  # a key that does not match, at start
        ServerTls(pki.live.cert, pki.client.key)
    with pytest.raises(InvalidInput, match="TLS: cannot load"):
        ServerTls(tmp_path / "missing.pem", pki.live.key)


async def test_guardad_serve_and_check_over_mutual_tls(pki: Pki, tmp_path: Path) -> None:
    """The settings as a deployment gives them (GUARDAD_TLS_* in the environment of `guardad serve`), and the
    CLI's TLS options, over REST and gRPC."""
    root = Path(__file__).resolve().parents[2]
    port, grpc_port = free_port(), free_port()
    env = {
        **os.environ,
        "PYTHONPATH": str(root),
        "GUARDAD_PORT": str(port),
        "GUARDAD_GRPC_PORT": str(grpc_port),
        "GUARDAD_GATEWAY_AUTH_DISABLED": "true",
        "GUARDAD_GATEWAY_PERCEPTION": "false",
        "GUARDAD_TLS_CERT_FILE": str(pki.live.cert),
        "GUARDAD_TLS_KEY_FILE": str(pki.live.key),
        "GUARDAD_TLS_CLIENT_CA_FILE": str(pki.ca.cert_file),
    }
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "clients.cli", "serve", env=env, stderr=asyncio.subprocess.DEVNULL
    )
    tls = ClientTls(pki.ca.cert_file, pki.client.cert, pki.client.key)
    try:
        async with httpx.AsyncClient(verify=tls.ssl_context()) as http:
            deadline = time.monotonic() + 60
            while True:
                assert proc.returncode is None and time.monotonic() < deadline, "the server did not start"
                try:
                    if (await http.get(f"https://127.0.0.1:{port}/health/ready")).status_code == 200:
                        break
                except httpx.TransportError:
                    await asyncio.sleep(0.2)
        step = tmp_path / "step.json"
        step.write_text(json.dumps(STEP), encoding="utf-8")
        files = ["--ca-file", str(pki.ca.cert_file), "--cert-file", str(pki.client.cert)]
        files += ["--key-file", str(pki.client.key)]
        for where in (["--url", f"https://127.0.0.1:{port}"], ["--grpc", f"127.0.0.1:{grpc_port}"]):
            run = partial(subprocess.run, capture_output=True, text=True, timeout=60, env=env)
            cli = [sys.executable, "-m", "clients.cli", "check", str(step), *where, "--timeout", "3"]
            done = await asyncio.to_thread(run, [*cli, *files])
            assert done.returncode == 0, done.stderr
            assert json.loads(done.stdout)["seq"] == 1
            anonymous = await asyncio.to_thread(run, [*cli, "--ca-file", str(pki.ca.cert_file)])
            assert anonymous.returncode != 0 and "NotReady" in anonymous.stderr
    finally:
        proc.terminate()
        await asyncio.wait_for(proc.wait(), 30)
