"""TLS for the servers (HTTPS and gRPC on the same files, mutual TLS with a client CA) and for the service
clients, from PEM files that are reloaded when they change, without a restart.

Server side, :class:`ServerTls` (the ``GUARDAD_TLS_*`` settings of :class:`~services.core.settings.ServerSettings`):
uvicorn gets :meth:`ServerTls.rest_context` and grpc.aio :meth:`ServerTls.grpc_credentials`. With a client CA
the handshake refuses a client that presents no certificate, or one the CA did not sign, on both ports. Each
new handshake looks at the files' stat at most every ``reload_check_s``; when they changed, they are loaded
and validated by OpenSSL first, and a set that does not load (half-written, a key that does not match the
certificate) is logged and the old one stays. Connections already open keep the certificate they began with.

Client side, :class:`ClientTls`: the CA a client verifies a server against and the certificate it presents
(mutual TLS); :func:`aio_channel` opens a gRPC channel with it, or a plaintext one without. Over TLS the
channel follows its files too (:class:`ReloadingChannel`): a call looks at their stat at most every
``reload_check_s``, and a changed set that loads replaces the channel for new calls (calls already made finish
on the old one, closed after a grace period), so a renewed client certificate needs no restart either.
"""

from __future__ import annotations

import asyncio
import logging
import ssl
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import grpc
import grpc.aio

from services.core.errors import InvalidInput

if TYPE_CHECKING:
    from services.core.settings import ServerSettings

log = logging.getLogger(__name__)

_Stamp = tuple[tuple[int, int, int], ...]


@dataclass(frozen=True)
class _Material:
    """One loaded set of files: the PEM bytes (for gRPC) and the SSL context built from them (for REST)."""

    cert: bytes
    key: bytes
    client_ca: bytes | None
    stamp: _Stamp
    context: ssl.SSLContext


class ServerTls:
    """A server's certificate, key and (for mutual TLS) client CA, reloaded when the files change."""

    def __init__(
        self,
        cert_file: Path,
        key_file: Path,
        client_ca_file: Path | None = None,
        *,
        reload_check_s: float = 5.0,
    ) -> None:
        self.cert_file, self.key_file, self.client_ca_file = cert_file, key_file, client_ca_file
        self.reload_check_s = reload_check_s
        self.reloads = 0
        self._lock = threading.Lock()  # gRPC asks from its own threads
        try:
            self._material = self._load()
        except (OSError, ssl.SSLError, ValueError) as exc:
            raise InvalidInput(f"TLS: cannot load {self._files()}: {exc}") from exc
        self._checked = time.monotonic()

    @classmethod
    def from_settings(cls, server: ServerSettings) -> ServerTls | None:
        """The server's TLS, or None when ``tls_cert_file`` is unset (plaintext)."""
        if server.tls_cert_file is None or server.tls_key_file is None:
            return None
        return cls(
            server.tls_cert_file,
            server.tls_key_file,
            server.tls_client_ca_file,
            reload_check_s=server.tls_reload_check_s,
        )

    @property
    def mutual(self) -> bool:
        """Whether clients must present a certificate the client CA signed."""
        return self.client_ca_file is not None

    def _files(self) -> str:
        return ", ".join(
            str(p) for p in (self.cert_file, self.key_file, self.client_ca_file) if p is not None
        )

    def _stamp(self) -> _Stamp:
        paths = [self.cert_file, self.key_file, *([self.client_ca_file] if self.client_ca_file else [])]
        return tuple((s.st_mtime_ns, s.st_size, s.st_ino) for s in (p.stat() for p in paths))

    def _load(self) -> _Material:
        before = self._stamp()
        cert, key = self.cert_file.read_bytes(), self.key_file.read_bytes()
        client_ca = self.client_ca_file.read_bytes() if self.client_ca_file is not None else None
        context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)  # TLS 1.2 at least
        context.load_cert_chain(self.cert_file, self.key_file)  # checks that the key matches
        if self.client_ca_file is not None:
            context.load_verify_locations(cafile=self.client_ca_file)
            context.verify_mode = ssl.CERT_REQUIRED
        context.sni_callback = self._select  # every handshake, SNI or not: swaps in the current context
        if self._stamp() != before:  # written to while read: the next check tries again
            raise ValueError("the files changed while they were read")
        return _Material(cert, key, client_ca, before, context)

    def current(self) -> _Material:
        """The material in force, after loading the files anew if they changed (checked at most every
        ``reload_check_s``)."""
        material = self._material
        if time.monotonic() - self._checked < self.reload_check_s:
            return material
        with self._lock:
            if time.monotonic() - self._checked < self.reload_check_s:
                return self._material
            self._checked = time.monotonic()
            try:
                if self._stamp() == self._material.stamp:
                    return self._material
                self._material = self._load()
            except (OSError, ssl.SSLError, ValueError) as exc:
                log.warning("TLS: not reloaded, the old certificate stays: %s: %s", self._files(), exc)
                return self._material
            self.reloads += 1
            log.info("TLS: certificate reloaded from %s", self._files())
            return self._material

    def _select(self, connection: Any, server_name: str | None, context: ssl.SSLContext) -> None:
        current = self.current().context
        if connection.context is not current:
            connection.context = current

    def rest_context(self) -> ssl.SSLContext:
        """The SSL context to serve HTTPS with (uvicorn's ``config.ssl``); each handshake switches to the
        context of the current files."""
        return self.current().context

    def grpc_credentials(self) -> grpc.ServerCredentials:
        """Server credentials that gRPC asks, at each handshake, for the current files."""
        first = self.current()
        served = [first]

        def configuration(m: _Material) -> grpc.ServerCertificateConfiguration:
            return grpc.ssl_server_certificate_configuration([(m.key, m.cert)], root_certificates=m.client_ca)

        def fetch() -> grpc.ServerCertificateConfiguration | None:
            try:
                material = self.current()
            except Exception:  # never let gRPC's thread see an exception: keep what is served
                log.exception("TLS: certificate check failed")
                return None
            if material is served[0]:
                return None  # unchanged
            served[0] = material
            return configuration(material)

        return grpc.dynamic_ssl_server_credentials(
            configuration(first),
            fetch,  # type: ignore[arg-type]  # the stub omits None, which gRPC documents as "unchanged"
            require_client_authentication=self.mutual,
        )


@dataclass(frozen=True)
class ClientTls:
    """What a client trusts and presents: ``ca_file`` (None: the system's CAs) verifies the server; ``cert_file``
    and ``key_file`` are its own certificate for servers that require mutual TLS. ``reload_check_s``: how often,
    at most, a channel's call checks whether the files changed (0: at every call)."""

    ca_file: Path | None = None
    cert_file: Path | None = None
    key_file: Path | None = None
    reload_check_s: float = 5.0

    def __post_init__(self) -> None:
        if (self.cert_file is None) != (self.key_file is None):
            raise InvalidInput("TLS: a client certificate needs both its certificate and its key file")

    def stamp(self) -> _Stamp:
        """The files' stat (a change of any means a new set to load)."""
        paths = [p for p in (self.ca_file, self.cert_file, self.key_file) if p is not None]
        return tuple((s.st_mtime_ns, s.st_size, s.st_ino) for s in (p.stat() for p in paths))

    def grpc_credentials(self) -> grpc.ChannelCredentials:
        """Credentials from the files as they are now; a key that does not match the certificate, or a file
        that is not PEM, raises here (ssl.SSLError), not at a later handshake."""
        if self.cert_file is not None and self.key_file is not None:
            ssl.create_default_context().load_cert_chain(self.cert_file, self.key_file)
        if self.ca_file is not None:
            ssl.create_default_context(cafile=self.ca_file)
        return grpc.ssl_channel_credentials(
            root_certificates=self.ca_file.read_bytes() if self.ca_file is not None else None,
            private_key=self.key_file.read_bytes() if self.key_file is not None else None,
            certificate_chain=self.cert_file.read_bytes() if self.cert_file is not None else None,
        )

    def ssl_context(self) -> ssl.SSLContext:
        """An SSL context for HTTPS clients (httpx ``verify=``)."""
        context = ssl.create_default_context(cafile=self.ca_file)
        if self.cert_file is not None and self.key_file is not None:
            context.load_cert_chain(self.cert_file, self.key_file)
        return context


def aio_channel(
    target: str,
    tls: ClientTls | None = None,
    options: Sequence[tuple[str, Any]] = (),
    interceptors: Sequence[grpc.aio.ClientInterceptor] = (),
) -> grpc.aio.Channel:
    """A grpc.aio channel to ``target``: over TLS with ``tls`` (following its files), else plaintext."""
    if tls is None:
        return grpc.aio.insecure_channel(target, options=list(options), interceptors=list(interceptors))
    return ReloadingChannel(target, tls, options, interceptors)


class ReloadingChannel(grpc.aio.Channel):
    """A TLS channel whose files are read again when they change (a rotated Kubernetes Secret, a cert-manager
    renewal): the stubs made on it keep working, each call going to the channel of the files in force.

    Each call looks at the files' stat at most every ``tls.reload_check_s``; a changed set is validated first
    (the key matches the certificate, the CA is PEM), and a set that does not load is logged and the old channel
    stays. A replaced channel is closed ``close_grace_s`` later, so the calls made on it finish there."""

    def __init__(
        self,
        target: str,
        tls: ClientTls,
        options: Sequence[tuple[str, Any]] = (),
        interceptors: Sequence[grpc.aio.ClientInterceptor] = (),
        *,
        close_grace_s: float = 30.0,
    ) -> None:
        self.target, self.tls, self.close_grace_s = target, tls, close_grace_s
        self._options, self._interceptors = list(options), list(interceptors)
        self.reloads = 0
        try:
            self._stamp = tls.stamp()
            self._channel = self._open()
        except (OSError, ssl.SSLError, ValueError) as exc:
            raise InvalidInput(f"TLS: cannot load the client's files for {target}: {exc}") from exc
        self._checked = time.monotonic()
        self._retired: set[asyncio.Task[None]] = set()

    def _open(self) -> grpc.aio.Channel:
        return grpc.aio.secure_channel(
            self.target, self.tls.grpc_credentials(), options=self._options, interceptors=self._interceptors
        )

    def current(self) -> grpc.aio.Channel:
        """The channel of the files in force, after opening a new one if they changed."""
        now = time.monotonic()
        if now - self._checked < self.tls.reload_check_s:
            return self._channel
        self._checked = now
        try:
            stamp = self.tls.stamp()
            if stamp == self._stamp:
                return self._channel
            fresh = self._open()
            if self.tls.stamp() != stamp:  # written to while read: the next check tries again
                raise ValueError("the files changed while they were read")
        except (OSError, ssl.SSLError, ValueError) as exc:
            log.warning("TLS: client files for %s not reloaded, the old ones stay: %s", self.target, exc)
            return self._channel
        old, self._channel, self._stamp = self._channel, fresh, stamp
        self.reloads += 1
        log.info("TLS: client certificate for %s reloaded", self.target)
        try:
            task = asyncio.get_running_loop().create_task(self._retire(old))
        except RuntimeError:  # no loop (a state query from a thread): the old channel goes with its last ref
            return fresh
        self._retired.add(task)
        task.add_done_callback(self._retired.discard)
        return fresh

    async def _retire(self, old: grpc.aio.Channel) -> None:
        await asyncio.sleep(self.close_grace_s)
        await old.close()

    # --- grpc.aio.Channel: the stubs' multicallables resolve the channel per call ----------------------------
    def unary_unary(self, method: str, *args: Any, **kwargs: Any) -> Any:
        return _PerCall(self, "unary_unary", method, args, kwargs)

    def unary_stream(self, method: str, *args: Any, **kwargs: Any) -> Any:
        return _PerCall(self, "unary_stream", method, args, kwargs)

    def stream_unary(self, method: str, *args: Any, **kwargs: Any) -> Any:
        return _PerCall(self, "stream_unary", method, args, kwargs)

    def stream_stream(self, method: str, *args: Any, **kwargs: Any) -> Any:
        return _PerCall(self, "stream_stream", method, args, kwargs)

    async def __aenter__(self) -> ReloadingChannel:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self, grace: float | None = None) -> None:
        for task in list(self._retired):
            task.cancel()
        await self._channel.close(grace)

    def get_state(self, try_to_connect: bool = False) -> grpc.ChannelConnectivity:
        return self.current().get_state(try_to_connect)

    async def wait_for_state_change(self, last_observed_state: grpc.ChannelConnectivity) -> None:
        await self.current().wait_for_state_change(last_observed_state)

    async def channel_ready(self) -> None:
        await self.current().channel_ready()


class _PerCall:
    """A stub's multicallable on a :class:`ReloadingChannel`: made on the channel in force at each call (and
    kept while that channel is)."""

    __slots__ = ("_owner", "_kind", "_method", "_args", "_kwargs", "_channel", "_callable")

    def __init__(
        self, owner: ReloadingChannel, kind: str, method: str, args: tuple[Any, ...], kwargs: dict[str, Any]
    ) -> None:
        self._owner, self._kind, self._method, self._args, self._kwargs = owner, kind, method, args, kwargs
        self._channel: grpc.aio.Channel | None = None
        self._callable: Callable[..., Any] | None = None

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        channel = self._owner.current()
        if channel is not self._channel or self._callable is None:
            self._callable = getattr(channel, self._kind)(self._method, *self._args, **self._kwargs)
            self._channel = channel
        return self._callable(*args, **kwargs)
