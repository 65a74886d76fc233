"""`rndf up`: a Zenoh router and every service as local processes, watched and restarted.

It reads deploy/services.toml (the same table compose is checked against), starts the router,
then each service with `RNDF_ZENOH_CONNECT` pointing at it, waits for each service's liveliness
token, restarts a service that dies (exponential backoff, reset after a stable minute), and on
SIGINT/SIGTERM stops everything (SIGTERM, then SIGKILL after a grace period) within 5 s.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from rndf_protocol.stopping import StopSignal
from rndf_protocol.transport import SessionConfig, live_services, open_session

log = logging.getLogger("rndf.launcher")
STOP_GRACE_S = 3.0
STABLE_S = 60.0


def find_services_file() -> Path:
    """deploy/services.toml of the checkout this package is installed from (or RNDF_SERVICES)."""
    env = os.environ.get("RNDF_SERVICES")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / "deploy" / "services.toml"
        if candidate.exists():
            return candidate
    raise FileNotFoundError("deploy/services.toml not found; set RNDF_SERVICES to its path")


def load_services(path: Path) -> dict:
    return tomllib.loads(path.read_text())


@dataclass
class Child:
    name: str
    command: list[str]
    env: dict[str, str]
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0
    next_start: float = 0.0
    log_path: Path | None = None
    history: list[float] = field(default_factory=list)

    def start(self) -> None:
        out = open(self.log_path, "ab") if self.log_path else subprocess.DEVNULL
        self.proc = subprocess.Popen(self.command, env=self.env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        self.started_at = time.monotonic()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def service(self) -> str:
        """The service this process runs (replicas are named `<service>#<k>`)."""
        return self.name.split("#")[0]


def _resolve(command: list[str]) -> list[str]:
    """`python` means this interpreter; console scripts come from this interpreter's bin/."""
    if command[0] == "python":
        return [sys.executable, *command[1:]]
    local = Path(sys.executable).parent / command[0]
    return [str(local) if local.exists() else command[0], *command[1:]]


def _port_open(endpoint: str) -> bool:
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((host, int(port))) == 0


class Launcher:
    def __init__(
        self,
        port: int | None = None,
        only: list[str] | None = None,
        log_dir: Path | None = None,
        extra_env: dict[str, str] | None = None,
        replicas: dict[str, int] | None = None,
    ) -> None:
        spec = load_services(find_services_file())
        listen = spec["router"]["listen"]
        if port is not None:
            listen = f"{listen.rsplit(':', 1)[0]}:{port}"
        self.endpoint = listen
        self.log_dir = log_dir
        base_env = {**os.environ, **(extra_env or {}), "RNDF_ZENOH_CONNECT": listen, "PYTHONUNBUFFERED": "1"}
        self.router = Child("router", _resolve(spec["router"]["command"]) + ["--listen", listen], dict(base_env))
        names = only or list(spec["services"])
        unknown = set(names) - set(spec["services"])
        if unknown:
            raise ValueError(f"unknown service(s) {sorted(unknown)}; known: {sorted(spec['services'])}")
        replicas = replicas or {}
        if any(n < 1 for n in replicas.values()) or set(replicas) - set(names):
            raise ValueError(f"replicas: counts >= 1 of started services, got {replicas}")
        self.children = [
            Child(
                name if k == 0 else f"{name}#{k + 1}",
                _resolve(spec["services"][name]["command"]),
                {**spec["services"][name].get("env", {}), **base_env},
            )
            for name in names
            for k in range(replicas.get(name, 1))
        ]
        for child in [self.router, *self.children]:
            if log_dir:
                log_dir.mkdir(parents=True, exist_ok=True)
                child.log_path = log_dir / f"{child.name}.log"
        self._stop = threading.Event()

    def start(self, timeout: float = 90.0) -> None:
        self.router.start()
        deadline = time.monotonic() + 10
        while not _port_open(self.endpoint):
            if time.monotonic() > deadline or not self.router.alive():
                self.stop()
                raise RuntimeError(f"the Zenoh router did not come up on {self.endpoint}")
            time.sleep(0.05)
        for child in self.children:
            child.start()
        self.session = open_session(SessionConfig(connect=(self.endpoint,)))
        self.wait_live([c.service for c in self.children], timeout)

    def wait_live(self, services: list[str], timeout: float) -> None:
        """Until as many instances of each service as listed are live (replicas count)."""
        deadline = time.monotonic() + timeout
        wanted = Counter(services)
        missing = set(wanted)
        while missing and time.monotonic() < deadline:
            live = Counter(service for service, _ in live_services(self.session, timeout=0.5))
            missing = {s for s, n in wanted.items() if live[s] < n}
            dead = [c.name for c in self.children if c.service in missing and not c.alive()]
            if dead:
                log.warning("service(s) exited during start-up: %s (see their logs)", dead)
                self.stop()
                raise RuntimeError(f"service(s) exited during start-up: {dead}")
            time.sleep(0.1)
        if missing:
            self.stop()
            raise RuntimeError(f"service(s) not live after {timeout:.0f} s: {sorted(missing)}")

    def supervise_once(self) -> None:
        now = time.monotonic()
        for child in [self.router, *self.children]:
            if child.alive() or self._stop.is_set():
                continue
            if child.next_start == 0.0:
                code = child.proc.returncode if child.proc else None
                stable = now - child.started_at > STABLE_S
                child.restarts = 0 if stable else child.restarts + 1
                delay = min(0.5 * 2**child.restarts, 10.0)
                child.next_start = now + delay
                log.warning("service %s exited (code %s); restarting in %.1f s (restart #%d)", child.name, code, delay, child.restarts + 1)
            elif now >= child.next_start:
                child.next_start = 0.0
                child.start()
                child.history.append(time.time())
                log.info("service %s restarted (pid %d)", child.name, child.proc.pid)

    def run(self) -> None:
        """Supervise until SIGTERM or SIGINT (call from the main thread), then stop everything."""
        signalled = StopSignal()
        while not signalled.wait(0.2) and not self._stop.is_set():
            self.supervise_once()
        self.stop()

    def stop(self) -> None:
        self._stop.set()
        procs = [c.proc for c in [*self.children, self.router] if c.proc is not None and c.proc.poll() is None]
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + STOP_GRACE_S
        for p in procs:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(1.0)
        if getattr(self, "session", None) is not None:
            self.session.close()
            self.session = None

    def table(self) -> list[dict]:
        return [
            {"service": c.name, "pid": c.proc.pid if c.proc else None, "alive": c.alive(), "log": str(c.log_path) if c.log_path else None}
            for c in [self.router, *self.children]
        ]
