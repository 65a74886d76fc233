"""Faults against the running stack: a descriptor killed during a solve, garbage sent to every
queryable, an oversized request."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from tests_support import DEMOS

from rndf_client import RelationClient
from rndf_client.commands import service_status
from rndf_protocol import DeadlineExceeded, InvalidArgument, RndfError, Unavailable, decode, keys
from rndf_protocol.demos import load_demos
from rndf_protocol.messages import REQUEST_TYPES, ErrorReply, HealthReply, HealthRequest
from rndf_protocol.transport import SessionConfig, call


@pytest.fixture(scope="module")
def client(stack):
    with RelationClient(SessionConfig(connect=(stack.endpoint,)), timeout=90) as c:
        yield c


def test_garbage_to_every_queryable_is_invalid_argument_and_services_stay_healthy(client):
    rng = np.random.default_rng(0)
    for verb in REQUEST_TYPES:
        key = f"{keys.PREFIX}/{verb}"
        for k in range(25):
            payload = bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8)) if k % 2 else b"\x85" + bytes(k)
            replies = list(client.session.get(key, payload=payload, timeout=10))
            assert len(replies) == 1 and replies[0].err is not None, key
            assert decode(replies[0].err.payload.to_bytes(), ErrorReply).code == "INVALID_ARGUMENT", key
    for service in keys.SERVICES:
        assert call(client.session, keys.health(service), HealthRequest(), HealthReply, timeout=10).ok


def test_oversized_request_is_refused_with_a_clear_error(client):
    huge = {"A": np.zeros((3_000_000, 3)), "B": np.zeros((10, 3))}
    with pytest.raises(InvalidArgument, match="exceeds"):
        client.solve("bowl_on_mug", huge)


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_descriptor_killed_during_a_solve(client):
    _, _, demos = load_demos(DEMOS / "bowl_on_mug")
    pcs = {"A": demos[3].cloud_A, "B": demos[3].cloud_B}
    pid = next(int(r["instance"].split("-")[0]) for r in service_status(client.session) if r["service"] == "descriptor")
    outcome: list = []

    def solve() -> None:
        start = time.monotonic()
        try:
            client.solve("bowl_on_mug", pcs, timeout=60)
            outcome.append(("ok", time.monotonic() - start))
        except RndfError as exc:
            outcome.append((exc, time.monotonic() - start))

    def cpu_ticks() -> int:  # user + system time of the descriptor and its worker processes, in clock ticks
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        total = 0
        for process in [pid, *map(int, children)]:
            try:
                fields = Path(f"/proc/{process}/stat").read_text().rsplit(")", 1)[1].split()
            except FileNotFoundError:
                continue
            total += int(fields[11]) + int(fields[12])
        return total

    idle = cpu_ticks()
    worker = threading.Thread(target=solve)
    worker.start()
    # kill it once it is working on this solve (a fixed sleep raced solves that now take ~1 s)
    busy_by = time.monotonic() + 30
    while cpu_ticks() < idle + 5 and time.monotonic() < busy_by:
        time.sleep(0.01)
    workers = [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    os.kill(pid, signal.SIGKILL)
    worker.join(90)
    # its worker processes go with it (they watch for being orphaned), not idle on forever
    gone_by = time.monotonic() + 15
    while any(_running(w) for w in workers) and time.monotonic() < gone_by:
        time.sleep(0.2)
    assert workers and not any(_running(w) for w in workers), workers
    error, seconds = outcome[0]
    assert isinstance(error, (Unavailable, DeadlineExceeded)), error
    assert seconds <= 62
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            result = client.solve("bowl_on_mug", pcs, timeout=60)
            break
        except Unavailable:
            time.sleep(1.0)
    assert result.T_B.matrix.shape == (4, 4), "the next solve must succeed once the launcher restarted the descriptor"


def test_concurrent_clients_get_their_own_replies(stack):
    """What `rndf soak` runs (8 x 50 there): every solve answered, each with its own request id."""
    from rndf_harness.soak import _load

    _, _, demos = load_demos(DEMOS / "bowl_on_mug")
    clouds = {"A": demos[0].cloud_A, "B": demos[0].cloud_B}
    load = _load(SessionConfig(connect=(stack.endpoint,)), "bowl_on_mug", clouds, clients=3, solves=2, stop_at=time.monotonic() + 300)
    assert load["answered"] == 6 and load["errors"] == 0 and load["mixed_up"] == 0, load
