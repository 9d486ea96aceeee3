"""Gateway benchmark: decisions/s at saturation and latency at fixed offered loads, REST and gRPC (unary and the
StreamSession stream), against the ceiling of the same server stack serving a fixed payload.

Topology (loopback only): the server is its own process, started the way ``guardad serve`` starts the gateway
(``serve_rest_and_grpc``: uvicorn + grpc.aio on one event loop), pinned to one core, embedded mode with the
session windows in the machine's Redis (a unique key prefix, deleted afterwards). The load driver is another
process pinned to the other core (raw HTTP/1.1 keep-alive connections and grpc.aio with pre-serialised
messages, so the driver is cheap next to the server). Each session has at most one step in flight (steps of
a session are sequential, as a vehicle's are), except on a stream, where steps are pipelined in order.

- saturation: closed loop, ``CONCURRENCY`` requests in flight, for ``SATURATION_S`` seconds;
- fixed loads: open loop at 100 / 300 / 500 requests/s for ``OPEN_S`` seconds each, latency measured from
  the scheduled send time (so queueing counts; no coordinated omission);
- bare ceiling: the same stack answering a fixed decision-sized payload (FastAPI route, gRPC method);
- frame path: 640x480 JPEG frames (bus.jpg resized with Pillow), in-process perception.

    python -m bench gateway              # writes bench/results/gateway.{json,md}
    python -m bench.gateway serve ...    # (internal) the server process
    python -m bench.gateway drive SPEC   # (internal) the driver process; prints its result as JSON
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import orjson
from fastapi import FastAPI, Request, Response

from bench.common import baseline_tree, commit_of, machine, write

ROOT = Path(__file__).resolve().parents[1]
API_KEY = "bench-key"
MODEL_CALL_MS = 1360.0
CONCURRENCY = 32
GRPC_CHANNELS = 8  # the gRPC driver's connections (sessions spread round robin)
WORKERS = 2  # the all-cores run: GUARDAD_WORKERS on this 2-core machine
SATURATION_S = 4.0
OPEN_S = 4.0
RATES = (100, 300, 500)
ENTITIES = 8
VIOLATION_EVERY = 10  # every 10th step runs a red light (violation -> conservative fallback, audit record)
FRAME_SIZE = (640, 480)


# --- workload ------------------------------------------------------------------------------------------------
def step_body(seq: int, *, violation: bool) -> dict[str, Any]:
    """One detections-path step (no session/seq/timestamp): ENTITIES tracked objects at fixed places."""
    entities = [
        {
            "id": f"e{i}",
            "class": ("car", "truck", "pedestrian", "cyclist")[i % 4],
            "position": [18.0 + 6.0 * i, (-1) ** i * (4.0 + i)],
            "velocity": [1.0, 0.0],
        }
        for i in range(ENTITIES)
    ]
    return {
        "action": {"lateral": "straight", "longitudinal": "accelerate" if violation else "keep"},
        "entities": entities,
        "environment": {"traffic_light": "red" if violation else "green"},
        "ego": {"speed": 8.0},
    }


def frame_jpeg() -> bytes:
    """bus.jpg resized to 640x480, JPEG quality 90."""
    from PIL import Image

    with Image.open(ROOT / "models" / "test-images" / "bus.jpg") as image:
        out = io.BytesIO()
        image.convert("RGB").resize(FRAME_SIZE, Image.Resampling.BILINEAR).save(out, "JPEG", quality=90)
        return out.getvalue()


# --- the server process --------------------------------------------------------------------------------------
async def _bare_payload() -> tuple[bytes, bytes]:
    """A fixed decision, as the guard would return it: REST JSON and the gRPC CheckResponse bytes."""
    from services.core.domain import Step
    from services.gateway.schema import CheckResponse
    from services.logic.core import LogicCore
    from services.logic.settings import LogicSettings

    core = LogicCore.from_settings(LogicSettings())
    step = Step.model_validate(
        {"session_id": "s", "seq": 1, "timestamp": 0.1, **step_body(1, violation=False)}
    )
    decision = (await core.update("bench", step)).decision
    response = CheckResponse(**decision.model_dump(), trace_id="0" * 32)
    from services.gateway.grpc_service import response_to_proto

    return response.model_dump_json().encode(), response_to_proto(response).SerializeToString()


async def serve_bare(server: Any) -> None:
    """The ceiling: the same server stack (uvicorn + grpc.aio, one loop) answering a fixed decision payload."""
    import grpc
    import grpc.aio

    from services.core.server import serve_rest_and_grpc

    rest_payload, grpc_payload = await _bare_payload()
    app = FastAPI()

    @app.post("/v1/guard/check")
    async def bare(request: Request) -> Response:
        await request.body()
        return Response(rest_payload, media_type="application/json")

    @app.get("/health/ready")
    async def ready() -> dict[str, str]:
        return {"status": "ready"}

    def grpc_factory(address: str, credentials: grpc.ServerCredentials | None) -> tuple[grpc.aio.Server, int]:
        async def check(request: bytes, context: Any) -> bytes:
            return grpc_payload

        handler = grpc.method_handlers_generic_handler(
            "guardad.v1.Guard", {"Check": grpc.unary_unary_rpc_method_handler(check)}
        )
        grpc_server = grpc.aio.server()
        grpc_server.add_generic_rpc_handlers((handler,))
        if credentials is not None:
            return grpc_server, grpc_server.add_secure_port(address, credentials)
        return grpc_server, grpc_server.add_insecure_port(address)

    async def close() -> None:
        return None

    await serve_rest_and_grpc("bare", server, app, grpc_factory, close)


def serve_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.gateway serve")
    parser.add_argument("--mode", choices=["guard", "bare"], default="guard")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--grpc-port", type=int, required=True)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--redis-url", default="redis://127.0.0.1:6379/0")
    parser.add_argument("--prefix", default="guardad-bench:")
    parser.add_argument("--perception", action="store_true")
    parser.add_argument("--history", default="auto", help="the inspector's history store (auto, off, ...)")
    parser.add_argument("--http", choices=["auto", "h11"], default="auto")
    parser.add_argument("--tls-cert", type=Path, help="serve TLS with this certificate (and --tls-key)")
    parser.add_argument("--tls-key", type=Path)
    parser.add_argument("--tls-client-ca", type=Path, help="mutual TLS: client certificates this CA signed")
    args = parser.parse_args(argv)
    if args.http == "h11":
        sys.modules["httptools"] = None  # type: ignore[assignment]  # uvicorn's "auto" then picks h11
    from services.core.logs import configure_logging
    from services.core.settings import ServerSettings
    from services.core.workers import run_workers
    from services.gateway.app import serve

    configure_logging("WARNING")  # the audit records are INFO; a deployment keeps them (see the results)
    server = ServerSettings(
        host="127.0.0.1",
        port=args.port,
        grpc_port=args.grpc_port,
        workers=args.workers,
        tls_cert_file=args.tls_cert,
        tls_key_file=args.tls_key,
        tls_client_ca_file=args.tls_client_ca,
    )
    if args.mode == "bare":
        return run_workers(server, serve_bare, log_level="WARNING")
    # The guard as `guardad serve` runs it, configured the way a deployment is: through the environment.
    os.environ.update(
        {
            "GUARDAD_GATEWAY_API_KEYS": f"{API_KEY}=bench",
            "GUARDAD_GATEWAY_PERCEPTION": "true" if args.perception else "false",
            "GUARDAD_GATEWAY_HISTORY_STORE": args.history,
            "GUARDAD_LOGIC_STORE": "redis",
            "GUARDAD_LOGIC_REDIS_URL": args.redis_url,
            "GUARDAD_LOGIC_REDIS_PREFIX": args.prefix,
        }
    )
    return run_workers(server, serve, log_level="WARNING")


# --- the driver process --------------------------------------------------------------------------------------
class _HttpConnection(asyncio.Protocol):
    """One keep-alive HTTP/1.1 connection with one request in flight; resolves (status, body)."""

    def __init__(self) -> None:
        self.transport: asyncio.Transport | None = None
        self.buffer = bytearray()
        self.waiter: asyncio.Future[tuple[int, bytes]] | None = None
        self.closed = asyncio.get_running_loop().create_future()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]  # uvloop's transports are not subclasses

    def connection_lost(self, exc: Exception | None) -> None:
        if self.waiter is not None and not self.waiter.done():
            self.waiter.set_exception(ConnectionError("connection lost"))
        if not self.closed.done():
            self.closed.set_result(None)

    def data_received(self, data: bytes) -> None:
        self.buffer += data
        end = self.buffer.find(b"\r\n\r\n")
        if end < 0:
            return
        head = bytes(self.buffer[:end]).lower()
        start = head.find(b"content-length:")
        length = int(head[start + 15 : head.find(b"\r\n", start) if head.find(b"\r\n", start) > 0 else None])
        if len(self.buffer) < end + 4 + length:
            return
        status = int(head[9:12])
        body = bytes(self.buffer[end + 4 : end + 4 + length])
        del self.buffer[: end + 4 + length]
        if self.waiter is not None and not self.waiter.done():
            self.waiter.set_result((status, body))

    async def request(self, raw: bytes) -> tuple[int, bytes]:
        assert self.transport is not None
        self.waiter = asyncio.get_running_loop().create_future()
        self.transport.write(raw)
        return await self.waiter


def _http_request(path: str, body: bytes, port: int) -> bytes:
    return (
        f"POST {path} HTTP/1.1\r\nhost: 127.0.0.1:{port}\r\ncontent-type: application/json\r\n"
        f"authorization: Bearer {API_KEY}\r\ncontent-length: {len(body)}\r\n\r\n"
    ).encode() + body


class _Workload:
    """Per-session sequence numbers and pre-serialised step bodies for one transport."""

    def __init__(self, transport: str, port: int, frame: bytes | None, tag: str) -> None:
        from services.core.domain import Step
        from services.logic.convert import step_to_proto
        from services.proto_gen.guardad.v1 import gateway_pb2

        self.transport, self.port, self.tag = transport, port, tag
        self.seqs: dict[str, int] = {}
        self.rest_tail: dict[bool, bytes] = {}
        self.grpc_template: dict[bool, Any] = {}
        self.pb = gateway_pb2
        for violation in (False, True):
            body = step_body(1, violation=violation)
            if frame is not None:
                body = {"action": body["action"], "environment": {"traffic_light": "none"}}
            extra = {"frame": {"jpeg_b64": base64.b64encode(frame).decode()}} if frame is not None else {}
            self.rest_tail[violation] = orjson.dumps({**body, **extra})[1:]
            msg = gateway_pb2.CheckRequest(
                step=step_to_proto(
                    Step.model_validate({"session_id": "x", "seq": 1, "timestamp": 0.0, **body})
                )
            )
            if frame is not None:
                msg.frame.jpeg = frame
            self.grpc_template[violation] = msg

    def next(self, session: str) -> tuple[bytes, bool]:
        seq = self.seqs.get(session, 0) + 1
        self.seqs[session] = seq
        violation = seq % VIOLATION_EVERY == 0
        sid = f"{self.tag}-{session}"
        if self.transport == "rest":
            head = b'{"session_id":"%s","seq":%d,"timestamp":%.3f,' % (sid.encode(), seq, seq * 0.1)
            return _http_request("/v1/guard/check", head + self.rest_tail[violation], self.port), violation
        msg = self.pb.CheckRequest()
        msg.CopyFrom(self.grpc_template[violation])
        msg.step.session_id, msg.step.seq, msg.step.timestamp = sid, seq, seq * 0.1
        return msg.SerializeToString(), violation


class _Result:
    def __init__(self) -> None:
        self.latencies: dict[bool, list[float]] = {False: [], True: []}
        self.errors: dict[str, int] = {}
        self.degraded = 0
        self.done = 0

    def error(self, what: str) -> None:
        self.errors[what] = self.errors.get(what, 0) + 1

    def summary(self, elapsed: float, offered: float | None) -> dict[str, Any]:
        every = sorted(self.latencies[False] + self.latencies[True])
        ok = sorted(self.latencies[False])

        def pct(xs: list[float], q: float) -> float | None:
            return round(xs[min(len(xs) - 1, int(q * len(xs)))] * 1000.0, 2) if xs else None

        return {
            "offered_rps": offered,
            "achieved_rps": round(self.done / elapsed, 1),
            "decisions": self.done,
            "median_ms": pct(every, 0.5),
            "p99_ms": pct(every, 0.99),
            "max_ms": round(every[-1] * 1000.0, 2) if every else None,
            "no_violation_median_ms": pct(ok, 0.5),
            "errors": sum(self.errors.values()),
            "error_kinds": self.errors,
            "degraded": self.degraded,
        }


async def _drive(spec: dict[str, Any]) -> dict[str, Any]:
    import grpc
    import grpc.aio

    transport: str = spec["transport"]  # rest | grpc | stream
    port = spec["port"] if transport == "rest" else spec["grpc_port"]
    frame = frame_jpeg() if spec.get("frame") else None
    work = _Workload(transport, port, frame, spec["tag"])
    result = _Result()
    loop = asyncio.get_running_loop()
    duration: float = spec["duration_s"]
    rate: float | None = spec.get("rate")
    concurrency: int = spec.get("concurrency", CONCURRENCY)
    limit = int(rate * duration) if rate else 10**9
    deadline = time.perf_counter() + duration
    hard_stop = deadline + 10.0  # nothing in flight is waited for past this
    metadata = (("authorization", f"Bearer {API_KEY}"),)
    # TLS (the TLS benchmark): the CA that signed the server's certificate, and a client certificate for mTLS.
    ssl_context, credentials = None, None
    if spec.get("tls_ca"):
        import ssl

        ssl_context = ssl.create_default_context(cafile=spec["tls_ca"])
        if spec.get("tls_cert"):
            ssl_context.load_cert_chain(spec["tls_cert"], spec["tls_key"])
        credentials = grpc.ssl_channel_credentials(
            Path(spec["tls_ca"]).read_bytes(),
            Path(spec["tls_key"]).read_bytes() if spec.get("tls_key") else None,
            Path(spec["tls_cert"]).read_bytes() if spec.get("tls_cert") else None,
        )
    # Several connections, as many clients make (a local subchannel pool each, or gRPC would share one): one
    # HTTP/2 connection reaches one worker process only.
    target, local_pool = f"127.0.0.1:{spec['grpc_port']}", [("grpc.use_local_subchannel_pool", 1)]
    channels = (
        [
            grpc.aio.secure_channel(target, credentials, options=local_pool)
            if credentials is not None
            else grpc.aio.insecure_channel(target, options=local_pool)
            for _ in range(spec.get("channels", GRPC_CHANNELS))
        ]
        if transport != "rest"
        else []
    )
    checks = [c.unary_unary("/guardad.v1.Guard/Check") for c in channels]
    check_of: dict[str, Any] = {}  # session -> its channel's Check, round robin
    pb = work.pb

    def record(started: float, violation: bool, degraded: bool) -> None:
        result.latencies[violation].append(time.perf_counter() - started)
        result.done += 1
        result.degraded += degraded

    connections: deque[_HttpConnection] = deque()

    async def connection() -> _HttpConnection:
        if connections:
            return connections.popleft()
        _, proto = await loop.create_connection(_HttpConnection, "127.0.0.1", port, ssl=ssl_context)
        return proto

    async def one(session: str, started: float) -> None:
        payload, violation = work.next(session)
        try:
            if transport == "rest":
                conn = await connection()
                status, body = await asyncio.wait_for(conn.request(payload), hard_stop - time.perf_counter())
                connections.append(conn)
                if status != 200:
                    result.error(f"http {status}")
                    return
                record(started, violation, b'"degraded":true' in body)
            else:
                check = check_of.setdefault(session, checks[len(check_of) % len(checks)])
                raw = await check(
                    payload, metadata=metadata, timeout=max(0.1, hard_stop - time.perf_counter())
                )
                record(started, violation, pb.CheckResponse.FromString(raw).decision.degraded)
        except grpc.aio.AioRpcError as exc:
            result.error(f"grpc {exc.code().name}")
        except (TimeoutError, ConnectionError, OSError) as exc:
            result.error(type(exc).__name__)

    async def stream_worker(index: int, per_stream_rate: float | None) -> None:
        channel = channels[index % len(channels)]
        call: Any = channel.stream_stream("/guardad.v1.Guard/StreamSession")(metadata=metadata)
        sent: deque[tuple[float, bool]] = deque()
        session = f"st{index}"

        async def reader() -> None:
            while sent:
                raw = await call.read()
                if raw is grpc.aio.EOF:
                    result.error("stream ended")
                    return
                started, violation = sent.popleft()
                record(started, violation, pb.CheckResponse.FromString(raw).decision.degraded)

        try:
            if per_stream_rate is None:  # closed loop: one step in flight per stream
                while time.perf_counter() < deadline:
                    payload, violation = work.next(session)
                    sent.append((time.perf_counter(), violation))
                    await call.write(payload)
                    await asyncio.wait_for(reader(), hard_stop - time.perf_counter())
            else:
                count = int(per_stream_rate * duration)
                start = time.perf_counter() + index / (per_stream_rate * concurrency)
                reading: asyncio.Task[None] | None = None
                for i in range(count):
                    at = start + i / per_stream_rate
                    await asyncio.sleep(max(0.0, at - time.perf_counter()))
                    payload, violation = work.next(session)
                    sent.append((at, violation))
                    await call.write(payload)
                    if reading is None or reading.done():
                        reading = asyncio.create_task(reader())
                while sent and time.perf_counter() < hard_stop:
                    if reading is None or reading.done():
                        reading = asyncio.create_task(reader())
                    await asyncio.wait([reading], timeout=hard_stop - time.perf_counter())
            await call.done_writing()
        except grpc.aio.AioRpcError as exc:
            result.error(f"grpc {exc.code().name}")
        except TimeoutError:
            result.error("TimeoutError")
        finally:
            call.cancel()

    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    if transport == "stream":
        per_stream = rate / concurrency if rate else None
        await asyncio.gather(*(stream_worker(i, per_stream) for i in range(concurrency)))
    elif rate is None:

        async def closed(index: int) -> None:
            while time.perf_counter() < deadline:
                await one(f"c{index}", time.perf_counter())

        await asyncio.gather(*(closed(i) for i in range(concurrency)))
    else:
        free: deque[str] = deque()
        made = 0
        tasks: set[asyncio.Task[None]] = set()

        async def session_call(session: str, at: float) -> None:
            try:
                await one(session, at)
            finally:
                free.append(session)

        for i in range(limit):
            at = wall0 + i / rate
            await asyncio.sleep(max(0.0, at - time.perf_counter()))
            if not free:
                made += 1
                free.append(f"o{made}")
            task = asyncio.create_task(session_call(free.popleft(), at))
            tasks.add(task)
            task.add_done_callback(tasks.discard)
        if tasks:
            _, pending = await asyncio.wait(set(tasks), timeout=max(0.0, hard_stop - time.perf_counter()))
            for task in pending:
                task.cancel()
                result.error("unfinished")
    elapsed = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    for conn in connections:
        assert conn.transport is not None
        conn.transport.close()
    for channel in channels:
        await channel.close()
    out = result.summary(elapsed, rate)
    out["driver_cpu"] = round(cpu / elapsed, 2)
    out["elapsed_s"] = round(elapsed, 3)  # 1.0 = the driver's core was busy all the time
    return out


def drive_main(argv: list[str]) -> int:
    spec = json.loads(argv[0])
    import uvloop

    with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
        print(json.dumps(runner.run(_drive(spec))), flush=True)
    return 0


# --- orchestration -------------------------------------------------------------------------------------------
def _cpus() -> tuple[set[int] | None, set[int] | None]:
    try:
        cores = sorted(os.sched_getaffinity(0))
    except AttributeError:
        return None, None
    if len(cores) < 2:
        return None, None
    return {cores[0]}, {cores[1]}


def _pinned(cpus: set[int] | None) -> Callable[[], None] | None:
    if cpus is None:
        return None
    return lambda: os.sched_setaffinity(0, cpus)


class _Server:
    def __init__(
        self,
        *args: str,
        cpus: set[int] | None,
        log: Path,
        env: dict[str, str] | None = None,
        ca: Path | None = None,
        client: tuple[Path, Path] | None = None,
        module: str = "bench.gateway",
        root: Path = ROOT,
    ) -> None:
        """``env``: more GUARDAD_ settings for the server (e.g. the Redis mode and its nodes); ``ca`` and
        ``client``: the server speaks TLS (readiness is then checked over HTTPS, mutual with ``client``);
        ``module``: whose ``serve`` command runs it; ``root``: the source tree it imports (another tree's
        services for a side-by-side run, see :func:`bench.common.baseline_tree`)."""
        from tests.redis_server import free_port

        self.port, self.grpc_port = free_port(), free_port()
        argv = [sys.executable, "-m", module, "serve", "--port", str(self.port)]
        argv += ["--grpc-port", str(self.grpc_port), *args]
        self.log = log.open("ab")
        self.ca, self.client = ca, client
        env = {**os.environ, **(env or {}), "PYTHONPATH": str(root)}
        self.proc = subprocess.Popen(
            argv, cwd=root, env=env, stdout=self.log, stderr=self.log, preexec_fn=_pinned(cpus)
        )
        self._wait()

    def _wait(self, timeout_s: float = 60.0) -> None:
        import ssl
        import urllib.request

        scheme = "https" if self.ca is not None else "http"
        context = ssl.create_default_context(cafile=self.ca) if self.ca is not None else None
        if context is not None and self.client is not None:
            context.load_cert_chain(*self.client)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"bench server exited with {self.proc.returncode} (see {self.log.name})")
            try:
                ready = f"{scheme}://127.0.0.1:{self.port}/health/ready"
                with urllib.request.urlopen(ready, timeout=1.0, context=context) as r:
                    if r.status == 200:
                        return
            except OSError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError("bench server did not become ready")

    def _tree(self) -> list[int]:
        """The server and its worker processes (when it runs several)."""
        pids = [self.proc.pid]
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
                except (OSError, ValueError):
                    continue
                if ppid == self.proc.pid:
                    pids.append(int(entry.name))
        return pids

    def cpu_s(self) -> float:
        total = 0
        for pid in self._tree():
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            total += int(fields[11]) + int(fields[12])
        return total / os.sysconf("SC_CLK_TCK")

    def rss_mb(self) -> float:
        total = 0
        for pid in self._tree():
            try:
                lines = Path(f"/proc/{pid}/status").read_text().splitlines()
            except OSError:
                continue
            total += sum(int(line.split()[1]) for line in lines if line.startswith("VmRSS:"))
        return round(total / 1024.0, 1)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


def _run_driver(server: _Server, cpus: set[int] | None, **spec: Any) -> dict[str, Any]:
    spec |= {"port": server.port, "grpc_port": server.grpc_port}
    cpu0 = server.cpu_s()
    proc = subprocess.run(
        [sys.executable, "-m", "bench.gateway", "drive", json.dumps(spec)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=spec["duration_s"] + 60,
        preexec_fn=_pinned(cpus),
    )
    if proc.returncode != 0:
        raise RuntimeError(f"driver failed: {proc.stderr[-3000:]}")
    out: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    # The driver's start-up (imports) is idle time for the server: divide by the load period only.
    out["server_cpu"] = round((server.cpu_s() - cpu0) / out["elapsed_s"], 2)
    return out


def _bare(
    cpus: tuple[set[int] | None, set[int] | None], seconds: float, tag: str, log: Path
) -> dict[str, Any]:
    """The bare ceilings (REST and gRPC) of one fresh bare server."""
    bare = _Server("--mode", "bare", cpus=cpus[0], log=log)
    try:
        return {
            t: _run_driver(bare, cpus[1], transport=t, duration_s=seconds, tag=f"{tag}{t}")
            for t in ("rest", "grpc")
        }
    finally:
        bare.stop()


def _guard(
    server: _Server, driver_cpus: set[int] | None, sat_s: float, open_s: float, tag: str
) -> dict[str, Any]:
    """Saturation and the fixed loads of one guard server, on every transport."""
    out: dict[str, Any] = {}
    for t in ("rest", "grpc", "stream"):
        _run_driver(server, driver_cpus, transport=t, duration_s=0.5, tag=f"w{tag}{t}")  # warm-up
        entry: dict[str, Any] = {
            "saturation": _run_driver(server, driver_cpus, transport=t, duration_s=sat_s, tag=f"s{tag}{t}")
        }
        for rate in RATES:
            entry[f"open_{rate}"] = _run_driver(
                server, driver_cpus, transport=t, duration_s=open_s, rate=rate, tag=f"o{rate}{tag}{t}"
            )
        out[t] = entry
    return out


def measure(out_dir: Path, *, quick: bool = False, baseline: Path | None = None) -> dict[str, Any]:
    """The whole run; with ``baseline`` (another source tree, e.g. a worktree of main) its guard is measured
    too, between the same two measurements of the bare ceilings."""
    from tests.redis_server import delete_prefixed, ensure_redis_url, unique_prefix

    server_cpus, driver_cpus = _cpus()
    scale = 0.25 if quick else 1.0
    sat_s, open_s = SATURATION_S * scale, OPEN_S * scale
    url = ensure_redis_url()
    prefix = unique_prefix()
    log = Path(tempfile.gettempdir()) / "guardad-bench-gateway-server.log"
    log.write_bytes(b"")
    results: dict[str, Any] = {
        "machine": machine(),
        "pinned": server_cpus is not None,
        "server": "uvicorn (httptools if installed) + grpc.aio, one process, asyncio loop",
        "entities_per_step": ENTITIES,
        "violation_every": VIOLATION_EVERY,
        "concurrency": CONCURRENCY,
        "load_average_at_start": os.getloadavg()[0],
    }
    tag = prefix.split("-")[-1].rstrip(":")[:8]
    cpus = (server_cpus, driver_cpus)
    try:
        results["bare"] = _bare(cpus, sat_s, f"b{tag}", log)
        guard = _Server("--redis-url", url, "--prefix", prefix, cpus=server_cpus, log=log)
        try:
            results.update(_guard(guard, driver_cpus, sat_s, open_s, tag))
            results["server_rss_mb"] = guard.rss_mb()
        finally:
            guard.stop()
        if baseline is not None:
            root = baseline_tree(baseline, Path(tempfile.mkdtemp(prefix="guardad-base-")))
            base = _Server("--redis-url", url, "--prefix", prefix, cpus=server_cpus, log=log, root=root)
            try:
                results["baseline"] = {"source": str(baseline), "commit": commit_of(baseline)} | _guard(
                    base, driver_cpus, sat_s, open_s, f"m{tag}"
                )
            finally:
                base.stop()
        # The ceilings again: a run whose ceilings moved judges no target (the machine changed under it).
        results["bare_end"] = _bare(cpus, sat_s, f"e{tag}", log)
        # All cores: GUARDAD_WORKERS=2, nothing pinned (the driver shares the cores with the server).
        if server_cpus is not None:
            results["workers"] = WORKERS
            bare2 = _Server("--mode", "bare", "--workers", str(WORKERS), cpus=None, log=log)
            try:
                results["bare_workers"] = {
                    t: _run_driver(bare2, None, transport=t, duration_s=sat_s, tag=f"b2{tag}")
                    for t in ("rest", "grpc")
                }
            finally:
                bare2.stop()
            guard2 = _Server(
                "--redis-url", url, "--prefix", prefix, "--workers", str(WORKERS), cpus=None, log=log
            )
            try:
                results["guard_workers"] = {}
                for t in ("rest", "grpc", "stream"):
                    _run_driver(guard2, None, transport=t, duration_s=0.5, tag=f"w2{tag}{t}")  # warm-up
                    results["guard_workers"][t] = _run_driver(
                        guard2, None, transport=t, duration_s=sat_s, tag=f"s2{tag}{t}"
                    )
            finally:
                guard2.stop()
        try:
            results["frame"] = _frames(url, prefix, cpus, sat_s, tag, log)
        except (RuntimeError, OSError) as exc:  # no model fetched yet (`make models`): the rest still counts
            results["frame"] = {"skipped": str(exc).strip().splitlines()[-1]}  # the cause, not the traceback
    finally:
        asyncio.run(delete_prefixed(url, prefix))
    results["load_average_at_end"] = os.getloadavg()[0]
    results["summary"] = _summary(results)
    return results


def _frames(
    url: str, prefix: str, cpus: tuple[set[int] | None, set[int] | None], sat_s: float, tag: str, log: Path
) -> dict[str, Any]:
    """The frame path: one and four frames in flight, REST and gRPC."""
    server_cpus, driver_cpus = cpus
    out: dict[str, Any] = {}
    framed = _Server("--redis-url", url, "--prefix", prefix, "--perception", cpus=server_cpus, log=log)
    try:
        for t in ("rest", "grpc"):
            frames = {"frame": True, "transport": t}
            _run_driver(framed, driver_cpus, duration_s=0.5, concurrency=1, tag=f"fw{tag}{t}", **frames)
            out[t] = {
                "one_in_flight": _run_driver(
                    framed, driver_cpus, duration_s=sat_s, concurrency=1, tag=f"f1{tag}{t}", **frames
                ),
                "saturation": _run_driver(
                    framed, driver_cpus, duration_s=sat_s, concurrency=4, tag=f"f4{tag}{t}", **frames
                ),
            }
    finally:
        framed.stop()
    return out


TRANSPORTS = ("rest", "grpc", "stream")
BARE_OF = {"rest": "rest", "grpc": "grpc", "stream": "grpc"}  # each transport's bare ceiling
LABELS = {"rest": "REST", "grpc": "gRPC unary", "stream": "gRPC StreamSession"}
DRIFT_LIMIT = 0.10
"""A run whose bare ceilings moved more than this between its start and its end judges no target."""


def _summary(r: dict[str, Any]) -> dict[str, Any]:
    candidates = {f"{t}, 1 worker": r[t]["saturation"]["achieved_rps"] for t in TRANSPORTS}
    for t, v in r.get("guard_workers", {}).items():
        candidates[f"{t}, {r['workers']} workers"] = v["achieved_rps"]
    best_config = max(candidates, key=candidates.__getitem__)
    best = candidates[best_config]
    start = {b: r["bare"][b]["achieved_rps"] for b in ("rest", "grpc")}
    end = {b: r["bare_end"][b]["achieved_rps"] for b in ("rest", "grpc")}
    drift = {b: round(end[b] / start[b] - 1.0, 3) for b in start}
    steady = all(abs(d) <= DRIFT_LIMIT for d in drift.values())
    ceilings = {b: (start[b] + end[b]) / 2.0 for b in start}  # each run's ratio: to the mean of the two
    rps = {t: r[t]["saturation"]["achieved_rps"] for t in TRANSPORTS}
    ratios = {t: round(rps[t] / ceilings[BARE_OF[t]], 3) for t in TRANSPORTS}
    p99_300 = {t: r[t]["open_300"]["p99_ms"] or 1e9 for t in TRANSPORTS}
    framed = "skipped" not in r["frame"]
    frame_median = (
        min(r["frame"][t]["one_in_flight"]["median_ms"] or 1e9 for t in ("rest", "grpc")) if framed else None
    )
    ok_median = min(r[t]["open_100"]["no_violation_median_ms"] or 1e9 for t in TRANSPORTS)
    errors = sum(v["errors"] for t in TRANSPORTS for v in r[t].values() if isinstance(v, dict))
    if framed:
        errors += sum(v["errors"] for t in ("rest", "grpc") for v in r["frame"][t].values())
    errors += sum(v["errors"] for v in r.get("guard_workers", {}).values())

    def judged(ok: bool) -> str:
        return ("met" if ok else "missed") if steady else "not judged"

    out: dict[str, Any] = {
        "best_detections_rps": best,
        "best_detections_config": best_config,
        "bare_ceiling_drift": drift,
        "ceilings_steady": steady,
        "ratio_to_bare": ratios,
        "p99_at_300_ms": p99_300,
        "best_frame_median_ms": frame_median,
        "no_violation_overhead_pct": round(100.0 * ok_median / MODEL_CALL_MS, 3),
        "errors": errors,
        "targets": {
            "rest_ge_2000_per_core": judged(rps["rest"] >= 2000),
            "stream_ge_3000_per_core": judged(rps["stream"] >= 3000),
            "ratio_ge_0.3_every_transport": judged(min(ratios.values()) >= 0.3),
            "p99_at_300_le_10ms_every_transport": judged(max(p99_300.values()) <= 10.0),
            "frame_median_le_40ms": judged(frame_median <= 40.0) if frame_median is not None else "not run",
            "no_violation_overhead_le_3pct": judged(100.0 * ok_median / MODEL_CALL_MS <= 3.0),
        },
    }
    if "baseline" in r:
        out["against_baseline"] = {
            t: {
                "decisions_per_s_ratio": round(rps[t] / r["baseline"][t]["saturation"]["achieved_rps"], 3),
                "cpu_per_decision_ratio": round(
                    _cpu(r[t]["saturation"]) / _cpu(r["baseline"][t]["saturation"]), 3
                ),
            }
            for t in TRANSPORTS
        }
    return out


def _cpu(sat: dict[str, Any]) -> float:
    return float(sat["server_cpu"]) / max(float(sat["achieved_rps"]), 1e-9)


def _guard_rows(r: dict[str, Any], g: dict[str, Any], ceilings: dict[str, float]) -> list[str]:
    rows = []
    for t in TRANSPORTS:
        sat = g[t]["saturation"]
        bare = (
            f"{r['bare'][BARE_OF[t]]['achieved_rps']:.0f} / {r['bare_end'][BARE_OF[t]]['achieved_rps']:.0f}"
        )
        rows.append(
            f"| {LABELS[t]} | {sat['achieved_rps']:.0f} | {bare} | {sat['achieved_rps'] / ceilings[BARE_OF[t]]:.2f} | "
            f"{sat['median_ms']} / {sat['p99_ms']} | "
            + " | ".join(
                f"{g[t][f'open_{x}']['achieved_rps']:.0f}: {g[t][f'open_{x}']['median_ms']} / {g[t][f'open_{x}']['p99_ms']}"
                for x in RATES
            )
            + f" | {sat['server_cpu']} / {sat['driver_cpu']} | {_cpu_ms(sat)} |"
        )
    return rows


def _markdown(r: dict[str, Any]) -> str:
    m, s = r["machine"], r["summary"]
    ceilings = {
        b: (r["bare"][b]["achieved_rps"] + r["bare_end"][b]["achieved_rps"]) / 2.0 for b in ("rest", "grpc")
    }
    header = (
        "| transport | decisions/s at saturation | bare ceiling req/s, start / end | ratio | sat. median / p99 ms | "
        + " | ".join(f"{x} rps: achieved: median / p99 ms" for x in RATES)
        + " | server / driver CPU | server CPU ms per decision |\n|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = _guard_rows(r, r, ceilings)
    baseline_table = ""
    if "baseline" in r:
        vs = s["against_baseline"]
        baseline_table = (
            f"\n\nThe baseline's guard (`{r['baseline']['source']}` at {str(r['baseline'].get('commit'))[:12]}: the same driver, server settings and "
            "pinning, between the same two measurements of the ceilings):\n\n"
            + header
            + "\n".join(_guard_rows(r, r["baseline"], ceilings))
            + "\n\nThis tree against the baseline: "
            + ", ".join(
                f"{LABELS[t]} {vs[t]['decisions_per_s_ratio']:.2f}× the decisions/s at "
                f"{vs[t]['cpu_per_decision_ratio']:.2f}× the CPU per decision"
                for t in TRANSPORTS
            )
            + "."
        )
    wrows = []
    for t in TRANSPORTS:
        if t not in r.get("guard_workers", {}):
            continue
        sat = r["guard_workers"][t]
        bare = r["bare_workers"][BARE_OF[t]]["achieved_rps"]
        wrows.append(
            f"| {LABELS[t]} | {sat['achieved_rps']:.0f} | {bare:.0f} | {sat['achieved_rps'] / bare:.2f} | "
            f"{sat['median_ms']} / {sat['p99_ms']} | {sat['server_cpu']} / {sat['driver_cpu']} | {_cpu_ms(sat)} | "
            f"{sat['errors']} / {sat['degraded']} |"
        )
    workers_table = (
        f"\n\nAll cores: `GUARDAD_WORKERS={r['workers']}` (processes sharing the ports with SO_REUSEPORT; the kernel spreads connections — the REST driver's 32 and the gRPC driver's 8 — over them), nothing "
        "pinned, so the load driver takes its share of the same two cores; saturation as above (not a target's run).\n\n"
        "| transport | decisions/s at saturation | bare ceiling req/s (same workers) | ratio | sat. median / p99 ms | "
        "server / driver CPU | server CPU ms per decision | errors / degraded |\n|---|---|---|---|---|---|---|---|\n"
        + "\n".join(wrows)
        if wrows
        else ""
    )
    frows = []
    for t in ("rest", "grpc") if "skipped" not in r["frame"] else ():
        one, sat = r["frame"][t]["one_in_flight"], r["frame"][t]["saturation"]
        frows.append(
            f"| {LABELS[t]} | {one['achieved_rps']:.1f} | {one['median_ms']} / {one['p99_ms']} | "
            f"{sat['achieved_rps']:.1f} | {sat['median_ms']} / {sat['p99_ms']} |"
        )
    t = s["targets"]

    def mark(verdict: str) -> str:
        return verdict if verdict == "met" else f"**{verdict}**"

    drift = s["bare_ceiling_drift"]
    steadiness = (
        f"Bare ceilings moved {drift['rest']:+.1%} (REST) and {drift['grpc']:+.1%} (gRPC) between the start and "
        f"the end of the run: "
        + (
            "within ±10%, so the targets are judged."
            if s["ceilings_steady"]
            else "more than ±10%, so **no target is judged on this run** (the machine changed under it)."
        )
    )
    rest_rps, stream_rps = r["rest"]["saturation"]["achieved_rps"], r["stream"]["saturation"]["achieved_rps"]
    return (
        "# Gateway benchmark\n\n"
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}. Loopback only. Server: one process "
        f"(uvicorn + grpc.aio on one asyncio loop, as `guardad serve` runs it), embedded mode, session windows in "
        f"Redis (127.0.0.1:6379), auth on, the inspector's history on (in the same Redis); {'server pinned to one core, load driver to the other' if r['pinned'] else 'not pinned'}"
        f" (Redis floats); 1-minute load average {r.get('load_average_at_start', '?')} at the start, "
        f"{r.get('load_average_at_end', '?')} at the end (above 2 means other work shared the cores). Detections path: {ENTITIES} entities per step, n=4, every {VIOLATION_EVERY}th step a "
        f"red-light violation (conservative fallback + audit record). Saturation: closed loop, {r['concurrency']} in "
        f"flight (streams: one step in flight per stream); gRPC over {GRPC_CHANNELS} connections. Fixed loads: open loop, latency from the scheduled send. "
        "The bare ceilings (the same server stack answering a fixed decision) are measured first and last; "
        "a ratio is to their mean.\n\n"
        + header
        + "\n".join(rows)
        + baseline_table
        + workers_table
        + "\n\nFrame path (640×480 JPEG, in-process perception, one detector thread):\n\n"
        "| transport | decisions/s, 1 in flight | median / p99 ms | decisions/s, 4 in flight | median / p99 ms |\n"
        "|---|---|---|---|---|\n"
        + ("\n".join(frows) or f"| not run: {r['frame'].get('skipped')} | | | | |")
        + "\n\n"
        + steadiness
        + "\n\nTargets (issue #18; one core):\n\n"
        f"- REST ≥ 2,000 decisions/s: {rest_rps:.0f} — {mark(t['rest_ge_2000_per_core'])}\n"
        f"- gRPC stream ≥ 3,000 decisions/s: {stream_rps:.0f} — {mark(t['stream_ge_3000_per_core'])}\n"
        f"- ratio to the bare ceiling ≥ 0.3 on every transport: "
        + ", ".join(f"{LABELS[x]} {v:.2f}" for x, v in s["ratio_to_bare"].items())
        + f" — {mark(t['ratio_ge_0.3_every_transport'])}\n"
        f"- p99 ≤ 10 ms at 300 decisions/s on every transport: "
        + ", ".join(f"{LABELS[x]} {v} ms" for x, v in s["p99_at_300_ms"].items())
        + f" — {mark(t['p99_at_300_le_10ms_every_transport'])}\n"
        f"- (earlier) frame path median ≤ 40 ms: {s['best_frame_median_ms']} ms — {mark(t['frame_median_le_40ms'])}\n"
        f"- (earlier) no-violation decision overhead ≤ 3% of a {MODEL_CALL_MS / 1000:.2f} s model call: "
        f"{s['no_violation_overhead_pct']}% — {mark(t['no_violation_overhead_le_3pct'])}\n"
        f"- best detections-path throughput, any configuration: {s['best_detections_rps']:.0f} ({s['best_detections_config']})\n"
        f"- errors over the whole run: {s['errors']}\n"
    )


def _cpu_ms(sat: dict[str, Any]) -> str:
    """Server CPU time per decision: the cost of one decision, less sensitive to a noisy machine than rates."""
    return f"{1000.0 * sat['server_cpu'] / sat['achieved_rps']:.2f}" if sat["achieved_rps"] else "—"


def run(out_dir: Path, *, quick: bool = False, baseline: Path | None = None) -> dict[str, Any]:
    results = measure(out_dir, quick=quick, baseline=baseline)
    write(out_dir, "gateway", results, _markdown(results))
    return results


def main(argv: list[str]) -> int:
    if argv and argv[0] == "serve":
        return serve_main(argv[1:])
    if argv and argv[0] == "drive":
        return drive_main(argv[1:])
    parser = argparse.ArgumentParser(prog="python -m bench.gateway")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--quick", action="store_true", help="a quarter of the durations (a smoke run)")
    parser.add_argument(
        "--baseline", type=Path, help="another source tree (e.g. a worktree of main): its guard side by side"
    )
    args = parser.parse_args(argv)
    print(_markdown(run(args.out, quick=args.quick, baseline=args.baseline)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
