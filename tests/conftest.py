"""Shared fixtures for cross-service tests: a whole local stack started with `rndf up`."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # tests_support.py, under --import-mode=importlib

REPO = Path(__file__).resolve().parents[1]
RNDF = str(Path(sys.executable).with_name("rndf"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stack:
    def __init__(self, tmp: Path, only: list[str] | None = None) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.log_dir = tmp / "logs"
        self.viz_dir = tmp / "rerun"  # every service records the shared Rerun recording here
        cmd = [RNDF, "up", "--port", str(self.port), "--log-dir", str(self.log_dir), "--viz-dir", str(self.viz_dir)]
        if only:
            cmd += ["--only", *only]
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=open(tmp / "launcher.err", "wb"), text=True)
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError(f"rndf up exited ({self.proc.poll()}): {(tmp / 'launcher.err').read_text()[-2000:]}")
            if line.startswith("{") and json.loads(line).get("event") == "ready":
                return
        raise RuntimeError("rndf up did not become ready")

    def stop(self, timeout: float = 10) -> float:
        start = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(timeout)
        return time.monotonic() - start


@pytest.fixture(scope="session")
def stack(tmp_path_factory):
    s = Stack(tmp_path_factory.mktemp("stack"))
    os.environ["RNDF_ZENOH_CONNECT"] = s.endpoint
    yield s
    s.stop()
