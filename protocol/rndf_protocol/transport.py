"""Thin Zenoh helpers: open a session, serve a verb on worker threads, call with a timeout.

Handlers never run on Zenoh's callback thread: the callback only queues the query, and a small
pool of worker threads decodes, computes and replies. A full queue is answered UNAVAILABLE at
once instead of stalling the network thread.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import zenoh

from rndf_protocol import keys, viz
from rndf_protocol.codec import decode, encode
from rndf_protocol.errors import DeadlineExceeded, Internal, InvalidArgument, RndfError, Unavailable, error_from_code
from rndf_protocol.messages import ErrorReply, HealthReply, HealthRequest
from rndf_protocol.stopping import StopSignal

R = TypeVar("R")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
log = logging.getLogger("rndf.transport")


@dataclass(frozen=True)
class SessionConfig:
    """How a process joins the Zenoh network. `config_file` (JSON5) wins over the fields."""

    mode: str = "client"
    connect: tuple[str, ...] = (DEFAULT_ROUTER,)
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    user: str | None = None  # user/password authentication against a secure router
    password: str | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"SessionConfig.mode: must be client, peer or router, got {self.mode!r}")
        if (self.user is None) != (self.password is None):
            raise ValueError("SessionConfig.user and SessionConfig.password: give both or neither")

    @classmethod
    def from_env(cls, **overrides: Any) -> SessionConfig:
        """ZENOH_CONFIG (a JSON5 file) or RNDF_ZENOH_CONNECT (comma-separated endpoints), and
        RNDF_ZENOH_USER with RNDF_ZENOH_PASSWORD (or RNDF_ZENOH_PASSWORD_FILE, e.g. a compose secret)."""
        env: dict[str, Any] = {}
        if os.environ.get("RNDF_ZENOH_USER"):
            env["user"] = os.environ["RNDF_ZENOH_USER"]
            secret_file = os.environ.get("RNDF_ZENOH_PASSWORD_FILE")
            env["password"] = Path(secret_file).read_text().strip() if secret_file else os.environ.get("RNDF_ZENOH_PASSWORD")
        if os.environ.get("ZENOH_CONFIG"):
            env["config_file"] = os.environ["ZENOH_CONFIG"]
        if os.environ.get("RNDF_ZENOH_CONNECT"):
            env["connect"] = tuple(e.strip() for e in os.environ["RNDF_ZENOH_CONNECT"].split(",") if e.strip())
        return cls(**{**env, **overrides})

    def to_zenoh(self) -> zenoh.Config:
        conf = zenoh.Config.from_file(self.config_file) if self.config_file else self._fields()
        if self.user is not None:
            conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": self.user, "password": self.password}))
        return conf

    def _fields(self) -> zenoh.Config:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if self.connect and self.mode != "router":
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        return conf


def open_session(config: SessionConfig | None = None) -> zenoh.Session:
    config = config or SessionConfig.from_env()
    try:
        return zenoh.open(config.to_zenoh())
    except zenoh.ZError as exc:
        raise Unavailable(f"cannot open a Zenoh session ({config}): {exc}") from None


def _reply_error(query: zenoh.Query, error: RndfError) -> None:
    query.reply_err(encode(ErrorReply(error.code.value, error.message)))


@dataclass
class _Verb:
    key: str
    request_type: type
    handler: Callable[[Any], Any]
    queryable: Any = None
    jobs: queue.Queue = field(default_factory=lambda: queue.Queue(maxsize=64))


class Server:
    """Queryables of one process, served by `workers` threads."""

    def __init__(self, session: zenoh.Session, workers: int = 2) -> None:
        self.session = session
        self._verbs: list[_Verb] = []
        self._jobs: queue.Queue = queue.Queue(maxsize=128)
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._work, daemon=True, name=f"rndf-worker-{i}") for i in range(workers)]
        for t in self._threads:
            t.start()

    def serve(self, key: str, request_type: type, handler: Callable[[Any], Any], complete: bool = True) -> None:
        verb = _Verb(key, request_type, handler)

        def on_query(query: zenoh.Query) -> None:
            try:
                self._jobs.put_nowait((verb, query))
            except queue.Full:
                _reply_error(query, Unavailable(f"{key}: overloaded, try again"))
                query.drop()

        verb.queryable = self.session.declare_queryable(key, on_query, complete=complete)
        self._verbs.append(verb)

    def _work(self) -> None:
        while not self._stop.is_set():
            try:
                verb, query = self._jobs.get(timeout=0.2)
            except queue.Empty:
                continue
            self._answer(verb, query)

    def _answer(self, verb: _Verb, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = decode(payload, verb.request_type)
            reply = verb.handler(request)
            query.reply(verb.key, encode(reply))
        except RndfError as exc:
            _reply_error(query, exc)
        except Exception as exc:
            log.exception("handler for %s failed", verb.key)
            _reply_error(query, Internal(f"{verb.key}: {type(exc).__name__}: {exc}"))
        finally:
            query.drop()

    def close(self) -> None:
        self._stop.set()
        for verb in self._verbs:
            verb.queryable.undeclare()
        for t in self._threads:
            t.join(timeout=2)


def call(session: zenoh.Session, key: str, request: Any, reply_type: type[R], timeout: float = 10.0) -> R:
    """Send `request` to the queryable at `key`; the decoded reply, or the typed error.

    Nobody serving the key: Unavailable (at once). Served but no answer in time: DeadlineExceeded.
    """
    start = time.monotonic()
    try:
        replies = session.get(key, payload=encode(request), timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE)
        for reply in replies:
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), reply_type)
            err = reply.err.payload.to_bytes()
            try:
                body = decode(err, ErrorReply)
            except InvalidArgument:
                # not ours: Zenoh itself answers a query that timed out with a plain-text error
                if time.monotonic() - start >= 0.9 * timeout:
                    raise DeadlineExceeded(f"{key}: no reply within {timeout:.1f} s") from None
                raise Internal(f"{key}: {err[:200].decode(errors='replace')}") from None
            raise error_from_code(body.code, body.message)
    except zenoh.ZError as exc:
        raise Unavailable(f"{key}: {exc}") from None
    elapsed = time.monotonic() - start
    if elapsed >= 0.9 * timeout:
        raise DeadlineExceeded(f"{key}: no reply within {timeout:.1f} s")
    raise Unavailable(f"{key}: no service is serving this key (is it running? try `rndf status`)")


class Balancer:
    """Calls to one service spread round-robin over its live replicas (each serves its verbs on
    its own instance key too); the instance list is refreshed every `refresh_s` and whenever a
    chosen replica turned out gone, in which case the shared key is used."""

    def __init__(self, session: zenoh.Session, service: str, refresh_s: float = 2.0) -> None:
        self.session = session
        self.service = service
        self.refresh_s = refresh_s
        self._instances: list[str] = []
        self._at = -float("inf")
        self._next = 0
        self._lock = threading.Lock()

    def pick(self) -> str | None:
        """The next live replica's instance name (None: none is known; the shared key serves)."""
        with self._lock:
            if time.monotonic() - self._at > self.refresh_s:
                self._instances = [i for s, i in live_services(self.session, timeout=0.5) if s == self.service]
                self._at = time.monotonic()
            if not self._instances:
                return None
            self._next = (self._next + 1) % len(self._instances)
            return self._instances[self._next]

    def call(self, verb: str, request: Any, reply_type: type[R], timeout: float = 10.0, instance: str | None = None) -> R:
        """`instance`: to that replica (one that holds what the request refers to), else the next."""
        instance = instance or self.pick()
        if instance is not None:
            try:
                return call(self.session, keys.instance_verb(self.service, instance, verb), request, reply_type, timeout)
            except Unavailable:
                self._at = -float("inf")  # that replica is gone: look again next time
        return call(self.session, keys.verb(self.service, verb), request, reply_type, timeout)


def live_services(session: zenoh.Session, timeout: float = 1.0) -> list[tuple[str, str]]:
    """(service, instance) of every liveliness token currently declared."""
    found = []
    for reply in session.liveliness().get(keys.ALIVE_ALL, timeout=timeout):
        if reply.ok is not None:
            try:
                found.append(keys.parse_alive(str(reply.ok.key_expr)))
            except ValueError:
                continue
    return sorted(set(found))


class ServiceRuntime:
    """What every service process has: a session, a liveliness token, a health queryable.

    runtime = ServiceRuntime("descriptor", version="0.1.0")
    runtime.serve("encode", EncodeRequest, core.encode)
    runtime.run_forever()
    """

    def __init__(
        self,
        service: str,
        version: str,
        session_config: SessionConfig | None = None,
        workers: int = 2,
        details: Callable[[], dict[str, str]] | None = None,
    ) -> None:
        if service not in keys.SERVICES:
            raise ValueError(f"unknown service {service!r}")
        self.service = service
        self.version = version
        self.instance = f"{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self.started = time.time()
        self.session = open_session(session_config)
        self.server = Server(self.session, workers)
        self._details = details or dict
        self._raw: list[Any] = []
        self.server.serve(keys.health(service), HealthRequest, self._health, complete=False)
        recording = viz.recording_from_env(service)
        self.traffic = viz.TrafficLogger(service, recording) if recording is not None else None
        self.token = self.session.liveliness().declare_token(keys.alive(service, self.instance))

    def _health(self, _: HealthRequest) -> HealthReply:
        return HealthReply(self.service, self.instance, self.version, time.time() - self.started, True, self._details())

    def serve(self, verb: str, request_type: type, handler: Callable[[Any], Any]) -> None:
        if self.traffic is not None:
            handler = self._recorded(verb, handler)
        self.server.serve(keys.verb(self.service, verb), request_type, handler)
        self.server.serve(keys.instance_verb(self.service, self.instance, verb), request_type, handler)

    def _recorded(self, verb: str, handler: Callable[[Any], Any]) -> Callable[[Any], Any]:
        def recorded(request: Any) -> Any:
            start = time.perf_counter()
            reply = handler(request)
            self.traffic(verb, request, reply, time.perf_counter() - start)
            return reply

        return recorded

    def declare_queryable(self, key: str, callback: Callable[[zenoh.Query], None]) -> None:
        """A raw queryable (answered on Zenoh's thread: keep `callback` trivial), undeclared on close."""
        self._raw.append(self.session.declare_queryable(key, callback))

    def run_forever(self) -> None:
        """Serve until SIGTERM or SIGINT (call from the main thread)."""
        stop = StopSignal()
        log.info("serving", extra={"instance": self.instance, "version": self.version})
        stop.wait()
        self.close()

    def close(self) -> None:
        if self.traffic is not None:
            self.traffic.rec.flush(timeout_sec=5.0)
        self.token.undeclare()
        for q in self._raw:
            q.undeclare()
        self.server.close()
        self.session.close()


def unimplemented(verb: str, issue: int) -> Callable[[Any], Any]:
    """Handler for a verb whose compute has not landed yet: a clear error, never a made-up result."""
    from rndf_protocol.errors import Unimplemented

    def handler(_: Any) -> Any:
        raise Unimplemented(f"{verb} is not available yet: its compute lands with issue #{issue}")

    return handler


def run_service(
    service: str,
    version: str,
    verbs: dict[str, tuple[type, Callable[[Any], Any]]],
    workers: int = 2,
    details: Callable[[], dict[str, str]] | None = None,
) -> None:
    """The whole transport shell of a service: declare its verbs and serve until SIGTERM/SIGINT."""
    runtime = ServiceRuntime(service, version, workers=workers, details=details)
    for name, (request_type, handler) in verbs.items():
        runtime.serve(name, request_type, handler)
    runtime.run_forever()
