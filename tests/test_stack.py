"""The launcher over real Zenoh on loopback: all services live and healthy, a killed service
restarted, a clean shutdown with no orphans."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import psutil
import pytest

from rndf_client.commands import service_status
from rndf_protocol import InvalidArgument, keys
from rndf_protocol.messages import EncodeReply, EncodeRequest, ExecuteReply, ExecuteRequest, Trajectory
from rndf_protocol.transport import SessionConfig, call, open_session


@pytest.fixture(scope="module")
def session(stack):
    s = open_session(SessionConfig(connect=(stack.endpoint,)))
    yield s
    s.close()


def test_every_service_is_live_and_healthy(session):
    rows = service_status(session)
    assert sorted(r["service"] for r in rows) == sorted(keys.SERVICES)
    assert all(r["ok"] and r["version"] for r in rows), rows


def test_execute_refuses_a_trajectory_beyond_the_joint_limits(session):
    bad = Trajectory(np.array([0.0, 1.0]), np.full((2, 7), 4.0), np.full(2, 0.08))
    with pytest.raises(InvalidArgument, match="joint limits"):
        call(session, keys.verb("planner", "execute"), ExecuteRequest(bad), ExecuteReply, timeout=10)


def test_bad_input_is_invalid_argument_over_the_wire(session):
    with pytest.raises(InvalidArgument, match="points"):
        call(session, keys.verb("descriptor", "encode"), EncodeRequest("mug", np.zeros((0, 3))), EncodeReply, timeout=10)


def test_descriptor_encodes_over_the_wire(session):
    pts = np.random.default_rng(0).normal(0, 0.04, (400, 3)) + [0.5, 0.0, 0.7]
    reply = call(session, keys.verb("descriptor", "encode"), EncodeRequest("mug", pts), EncodeReply, timeout=30)
    assert reply.latent.shape == (128, 3) and reply.model_version.startswith("ndf_mug@")  # the mug fine-tune
    np.testing.assert_allclose(reply.centre, pts.mean(0), atol=0.01)


def test_killed_service_is_restarted(session, stack):
    before = {r["service"]: r["instance"] for r in service_status(session)}
    pid = int(before["planner"].split("-")[0])
    os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        now = {r["service"]: r["instance"] for r in service_status(session)}
        if now.get("planner") not in (None, before["planner"]):
            break
        time.sleep(0.3)
    assert now.get("planner") not in (None, before["planner"]), "planner was not restarted"
    assert "restarting" in (stack.log_dir.parent / "launcher.err").read_text()


def test_clean_shutdown_leaves_no_orphans(session, stack):
    launcher = psutil.Process(stack.proc.pid)
    children = launcher.children(recursive=True)
    assert len(children) >= len(keys.SERVICES) + 1
    elapsed = stack.stop()
    assert elapsed < 5.0, f"shutdown took {elapsed:.1f} s"
    time.sleep(0.2)
    alive = [c for c in children if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
    assert not alive, f"orphans left: {alive}"
