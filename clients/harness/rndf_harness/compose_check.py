"""`make compose-check` (`rndf compose-check`): docker compose, built and run on this machine.

Installs the engine when missing (Debian's docker.io and docker-compose), builds a base image
from Debian packages when no registry can be pulled from (debootstrap, a CPython 3.11 venv and
this machine's CA bundle, `docker import`), builds every image, starts `docker compose up -d`,
waits for every healthcheck, then from the host: `RelationClient.solve` on a recorded demo, a
`rndf/place_pose` subscriber that receives that solve, one `rndf demo --connect` episode
through the containers, a short `rndf soak`, a killed descriptor container restarted and the
next solve succeeding; `docker compose down` must leave no container or network behind. Last,
solve latency through the containers beside `rndf up` on the same machine. `--secure` runs it
all with docker-compose.secure.yml and checks a client without credentials is refused.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]
BASE_IMAGE = "rndf/base:bookworm-py3.11"
PROJECT = "rndfcheck"
ENDPOINT = "tcp/127.0.0.1:7447"
# what the images' own apt-get lines add on python:3.11-slim, here already in the base
BASE_PACKAGES = "python3,python3-venv,ca-certificates,libgomp1,libusb-1.0-0,libgl1,libegl1,libglib2.0-0,passwd,netcat-openbsd"


class CheckFailed(RuntimeError):
    pass


def _run(cmd: list[str], timeout: float = 1800, env: dict | None = None, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})}, cwd=REPO)
    if check and done.returncode != 0:
        raise CheckFailed(f"{' '.join(cmd)} exited {done.returncode}: {(done.stderr or done.stdout)[-2000:]}")
    return done


def _step(summary: dict, name: str, fn: Callable[[], object]) -> object:
    """Run one check, timing it, and print a line as it ends (a long job shows progress)."""
    start = time.monotonic()
    print(f"compose-check: {name} ...", file=sys.stderr, flush=True)
    result = fn()
    summary.setdefault("seconds", {})[name] = round(time.monotonic() - start, 1)
    print(f"compose-check: {name} done in {summary['seconds'][name]:.0f} s", file=sys.stderr, flush=True)
    return result


def engine() -> list[str]:
    """The compose command, with an engine running (installed and started when missing)."""
    if shutil.which("dockerd") is None or (
        shutil.which("docker-compose") is None and _run(["docker", "compose", "version"], check=False).returncode
    ):
        _run(["apt-get", "update", "-qq"])
        _run(["apt-get", "install", "-y", "-qq", "docker.io", "docker-compose", "debootstrap"], env={"DEBIAN_FRONTEND": "noninteractive"})
    if _run(["docker", "info"], check=False).returncode != 0:
        log = open(REPO / "logs" / "dockerd.log", "a")
        subprocess.Popen(["dockerd", "--iptables=false"], stdout=log, stderr=log, start_new_session=True)
        for _ in range(60):
            if _run(["docker", "info"], check=False).returncode == 0:
                break
            time.sleep(1)
        else:
            raise CheckFailed("dockerd did not start within 60 s (see logs/dockerd.log)")
    return ["docker", "compose"] if _run(["docker", "compose", "version"], check=False).returncode == 0 else ["docker-compose"]


def base_image() -> str:
    """A python:3.11-slim stand-in from Debian packages: nothing can be pulled here."""
    if _run(["docker", "image", "inspect", BASE_IMAGE], check=False).returncode == 0:
        return BASE_IMAGE
    with tempfile.TemporaryDirectory(prefix="rndf-rootfs-") as root:
        _run(
            ["debootstrap", "--variant=minbase", f"--include={BASE_PACKAGES}", "bookworm", root, "http://deb.debian.org/debian"],
            timeout=3600,
        )
        _run(["chroot", root, "python3", "-m", "venv", "/opt/venv"])
        for cache in ("var/cache/apt/archives", "var/lib/apt/lists"):  # the packages' own .debs: 100+ MB
            _run(["find", str(Path(root) / cache), "-type", "f", "-delete"])
        # pip in the images reaches the registry the way pip here does: through this CA bundle
        shutil.copyfile("/etc/ssl/certs/ca-certificates.crt", Path(root) / "etc/ssl/certs/ca-certificates.crt")
        changes = [
            "ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
            "ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt",
            "ENV PIP_DISABLE_PIP_VERSION_CHECK=1",
            "ENV LANG=C.UTF-8",
        ]
        tar = subprocess.Popen(["tar", "-C", root, "-c", "."], stdout=subprocess.PIPE)
        args = ["docker", "import", *[a for c in changes for a in ("--change", c)], "-", BASE_IMAGE]
        done = subprocess.run(args, stdin=tar.stdout, capture_output=True, text=True)
        tar.wait()
        if done.returncode != 0:
            raise CheckFailed(f"docker import: {done.stderr[-1000:]}")
    return BASE_IMAGE


def cpu_torch_wheel() -> str:
    """The CPU build of torch 2.13.0 as pip resolves it here, into deploy/wheels for the images."""
    wheels = REPO / "deploy" / "wheels"
    found = sorted(wheels.glob("torch-2.13.0+cpu-*.whl"))
    if not found:
        index = os.environ.get("TORCH_INDEX_URL")
        _run(
            [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--dest", str(wheels), "torch==2.13.0+cpu"]
            + (["--index-url", index] if index else [])
        )
        found = sorted(wheels.glob("torch-2.13.0+cpu-*.whl"))
    if not found:
        raise CheckFailed("no CPU build of torch 2.13.0 resolved: set TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu")
    return found[0].name


def _clouds() -> dict[str, np.ndarray]:
    from rndf_protocol.demos import load_demos

    _, _, demos = load_demos(REPO / "services" / "solver" / "rndf_solver" / "demos" / "bowl_on_mug")
    return {"A": demos[2].cloud_A, "B": demos[2].cloud_B}


def _client(endpoint: str, secure: bool, user: str | None = "client"):
    from rndf_client import RelationClient
    from rndf_protocol.transport import SessionConfig

    credentials = {}
    if secure and user:
        line = next(x for x in (REPO / "deploy/zenoh/secure/credentials.txt").read_text().split() if x.startswith(f"{user}:"))
        credentials = {"user": user, "password": line.split(":", 1)[1]}
    return RelationClient(SessionConfig(connect=(endpoint,), **credentials), timeout=120)


def solve_latencies(endpoint: str, solves: int, secure: bool = False) -> list[float]:
    """Solves of the bowl task on a demo's clouds, each moved by up to 10 um (so no latent cache
    answers), after one untimed warm-up."""
    clouds, rng = _clouds(), np.random.default_rng(0)
    out = []
    with _client(endpoint, secure) as client:
        client.solve("bowl_on_mug", clouds)
        for _ in range(solves):
            moved = {k: v + rng.uniform(-1e-5, 1e-5, v.shape).astype(v.dtype) for k, v in clouds.items()}
            start = time.perf_counter()
            client.solve("bowl_on_mug", moved)
            out.append(time.perf_counter() - start)
    return out


class Compose:
    def __init__(self, command: list[str], secure: bool) -> None:
        files = ["-f", "docker-compose.yml"] + (["-f", "docker-compose.secure.yml"] if secure else [])
        self.command = [*command, "-p", PROJECT, *files]
        # no CPU wheel index is reachable here: torch comes from deploy/wheels (`cpu_torch_wheel`)
        self.env = {"RNDF_BASE_IMAGE": BASE_IMAGE, "TORCH_INDEX_URL": os.environ.get("TORCH_INDEX_URL", "")}

    def __call__(self, *args: str, timeout: float = 3600) -> subprocess.CompletedProcess:
        return _run([*self.command, *args], timeout=timeout, env=self.env)

    def containers(self) -> dict[str, str]:
        ids = _run(["docker", "ps", "-a", "-q", "--filter", f"label=com.docker.compose.project={PROJECT}"]).stdout.split()
        out = {}
        for cid in ids:
            name = _run(["docker", "inspect", "-f", '{{index .Config.Labels "com.docker.compose.service"}}', cid]).stdout.strip()
            out[name] = cid
        return out

    def wait_healthy(self, timeout: float = 600) -> float:
        start = time.monotonic()
        while time.monotonic() - start < timeout:
            states = {
                n: _run(["docker", "inspect", "-f", "{{.State.Health.Status}}", c], check=False).stdout.strip()
                for n, c in self.containers().items()
            }
            if states and all(s == "healthy" for s in states.values()):
                return time.monotonic() - start
            time.sleep(2)
        raise CheckFailed(f"not every container healthy within {timeout:.0f} s: {states}")


def check(secure: bool = False, solves: int = 10) -> dict:

    summary: dict = {"secure": secure}
    command = _step(summary, "engine", engine)
    _step(summary, "base image", base_image)
    summary["torch_wheel"] = _step(summary, "torch CPU wheel", cpu_torch_wheel)
    compose = Compose(command, secure)
    _step(summary, "build", lambda: compose("build"))
    images = {n: f"rndf/{n}:0.1.0" for n in ("router", "perception", "descriptor", "solver", "grasp", "planner", "sim")}
    summary["image_mb"] = {
        n: round(int(_run(["docker", "image", "inspect", "-f", "{{.Size}}", i]).stdout) / 1e6) for n, i in images.items()
    }
    try:
        _step(summary, "up", lambda: compose("up", "-d"))
        summary["healthy_s"] = round(_step(summary, "healthy", compose.wait_healthy), 1)
        clouds = _clouds()
        received = []

        def solve_and_hear() -> None:
            with _client(ENDPOINT, secure) as client:
                subscription = client.subscribe_place_pose(received.append)
                reply = client.solve("bowl_on_mug", clouds)
                for _ in range(50):
                    if any(p.request_id == reply.request_id for p in received):
                        break
                    time.sleep(0.1)
                subscription.close()
            if not any(p.request_id == reply.request_id for p in received):
                raise CheckFailed("the place_pose subscriber did not receive the solve")

        _step(summary, "solve and place_pose", solve_and_hear)
        if secure:

            def refused() -> None:
                try:
                    with _client(ENDPOINT, secure, user=None) as client:
                        client.solve("bowl_on_mug", clouds, timeout=10)
                except Exception as exc:  # zenoh refuses the session (an RndfError), or nothing answers it
                    summary["anonymous_client"] = f"refused: {type(exc).__name__}"
                    return
                raise CheckFailed("a client without credentials was served")

            _step(summary, "client without credentials refused", refused)
        if not secure:
            demo = _step(
                summary,
                "demo episode",
                lambda: _run([str(Path(sys.executable).with_name("rndf")), "demo", "--connect", ENDPOINT, "--json"], check=False),
            )
            episode = json.loads(demo.stdout.strip().splitlines()[-1])
            summary["demo"] = {
                "success": episode["success"],
                "reason": episode["reason"][:120],
                "stages": [s["stage"] for s in episode["stages"]],
            }
            from rndf_harness.soak import soak

            figures = _step(
                summary, "soak", lambda: soak(ENDPOINT, "bowl_on_mug", clouds, clients=2, solves=4, malformed=100, deadline_s=300)
            )
            summary["soak"] = {"mixed_up": figures["solves"]["mixed_up"], "healthy_after": all(figures["healthy_after"].values())}
            if figures["solves"]["mixed_up"] or not summary["soak"]["healthy_after"]:
                raise CheckFailed(f"soak: {figures}")

            def crash_descriptor() -> None:
                container = compose.containers()["descriptor"]
                pid = _run(["docker", "inspect", "-f", "{{.State.Pid}}", container]).stdout.strip()
                _run(["kill", "-9", pid])  # a crash, not a stop: the restart policy applies
                time.sleep(3)
                compose.wait_healthy(300)
                solve_latencies(ENDPOINT, 1)

            _step(summary, "descriptor killed, restarted, solving", crash_descriptor)
            summary["solve_s_containers"] = _step(summary, "latency through containers", lambda: solve_latencies(ENDPOINT, solves))
    finally:
        _step(summary, "down", lambda: compose("down", "--remove-orphans"))
    left = _run(["docker", "ps", "-a", "-q", "--filter", f"label=com.docker.compose.project={PROJECT}"]).stdout.split()
    networks = _run(["docker", "network", "ls", "-q", "--filter", f"label=com.docker.compose.project={PROJECT}"]).stdout.split()
    if left or networks:
        raise CheckFailed(f"compose down left {len(left)} containers and {len(networks)} networks")
    if not secure:
        summary["solve_s_rndf_up"] = _step(summary, "latency through rndf up", lambda: _rndf_up_latencies(solves))
        p50 = {k: float(np.median(summary[f"solve_s_{k}"])) for k in ("containers", "rndf_up")}
        summary["solve_p50_s"] = {k: round(v, 3) for k, v in p50.items()}
        summary["containers_over_rndf_up"] = round(p50["containers"] / p50["rndf_up"], 3)
    return summary


def _rndf_up_latencies(solves: int) -> list[float]:
    from rndf_client.launcher import Launcher

    launcher = Launcher(port=7447, log_dir=REPO / "logs" / "compose-check-rndf-up")
    launcher.start(timeout=300)
    try:
        return solve_latencies(ENDPOINT, solves)
    finally:
        launcher.stop()
