"""serve/call over a real Zenoh router on loopback, in-process."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from rndf_protocol import DeadlineExceeded, InvalidArgument, Unavailable, Unimplemented, encode
from rndf_protocol.messages import EncodeReply, EncodeRequest, HealthReply, HealthRequest
from rndf_protocol.transport import Server, ServiceRuntime, SessionConfig, call, live_services, open_session, unimplemented


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def network():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(SessionConfig(mode="router", connect=(), listen=(endpoint,)))
    client = open_session(SessionConfig(connect=(endpoint,)))
    server_session = open_session(SessionConfig(connect=(endpoint,)))
    yield endpoint, client, server_session
    for s in (client, server_session, router):
        s.close()


def _encode_handler(req: EncodeRequest) -> EncodeReply:
    if len(req.points) == 0:
        raise InvalidArgument("points: empty cloud")
    if req.category == "slow":
        time.sleep(1.5)
    if req.category == "boom":
        raise RuntimeError("kaboom")
    return EncodeReply(req.points.mean(0, keepdims=True).astype(np.float32), req.points.mean(0), "test@1")


@pytest.fixture(scope="module")
def server(network):
    _, _, session = network
    srv = Server(session, workers=2)
    srv.serve("rndf/descriptor/encode", EncodeRequest, _encode_handler)
    srv.serve("rndf/descriptor/localize", EncodeRequest, unimplemented("descriptor/localize", issue=4))
    time.sleep(0.3)
    yield srv
    srv.close()


def test_call_returns_the_typed_reply(network, server):
    _, client, _ = network
    pts = np.arange(12, dtype=np.float64).reshape(4, 3)
    reply = call(client, "rndf/descriptor/encode", EncodeRequest("mug", pts), EncodeReply, timeout=5)
    np.testing.assert_allclose(reply.centre, pts.mean(0))
    assert reply.model_version == "test@1"


def test_handler_errors_arrive_typed(network, server):
    _, client, _ = network
    with pytest.raises(InvalidArgument, match="empty cloud"):
        call(client, "rndf/descriptor/encode", EncodeRequest("mug", np.zeros((0, 3))), EncodeReply, timeout=5)
    with pytest.raises(Unimplemented, match="issue #4"):
        call(client, "rndf/descriptor/localize", EncodeRequest("mug", np.zeros((3, 3))), EncodeReply, timeout=5)


def test_unexpected_exception_is_internal_and_server_survives(network, server):
    from rndf_protocol import Internal

    _, client, _ = network
    with pytest.raises(Internal, match="kaboom"):
        call(client, "rndf/descriptor/encode", EncodeRequest("boom", np.zeros((3, 3))), EncodeReply, timeout=5)
    assert call(client, "rndf/descriptor/encode", EncodeRequest("mug", np.ones((3, 3))), EncodeReply, timeout=5)


def test_garbage_payload_is_invalid_argument(network, server):
    _, client, _ = network
    replies = list(client.get("rndf/descriptor/encode", payload=b"\x93\x01\x02", timeout=5))
    assert len(replies) == 1 and replies[0].err is not None
    from rndf_protocol import decode
    from rndf_protocol.messages import ErrorReply

    err = decode(replies[0].err.payload.to_bytes(), ErrorReply)
    assert err.code == "INVALID_ARGUMENT"
    # a request of the wrong message type is refused by name
    replies = list(client.get("rndf/descriptor/encode", payload=encode(HealthRequest()), timeout=5))
    assert "expected a EncodeRequest" in decode(replies[0].err.payload.to_bytes(), ErrorReply).message


def test_nobody_serving_is_unavailable_quickly(network):
    _, client, _ = network
    start = time.monotonic()
    with pytest.raises(Unavailable, match="no service"):
        call(client, "rndf/solver/solve", HealthRequest(), HealthReply, timeout=5)
    assert time.monotonic() - start < 4.5


def test_slow_handler_is_deadline_exceeded(network, server):
    _, client, _ = network
    with pytest.raises(DeadlineExceeded):
        call(client, "rndf/descriptor/encode", EncodeRequest("slow", np.ones((3, 3))), EncodeReply, timeout=0.5)


def test_concurrent_calls_get_their_own_replies(network, server):
    _, client, _ = network
    results: dict[int, float] = {}

    def one(i: int) -> None:
        pts = np.full((3, 3), float(i))
        results[i] = float(call(client, "rndf/descriptor/encode", EncodeRequest("mug", pts), EncodeReply, timeout=10).centre[0])

    threads = [threading.Thread(target=one, args=(i,)) for i in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == {i: float(i) for i in range(16)}


def test_runtime_declares_liveliness_and_health(network):
    endpoint, client, _ = network
    runtime = ServiceRuntime("grasp", "9.9.9", SessionConfig(connect=(endpoint,)))
    try:
        deadline = time.monotonic() + 5
        while ("grasp", runtime.instance) not in live_services(client) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ("grasp", runtime.instance) in live_services(client)
        health = call(client, "rndf/grasp/health", HealthRequest(), HealthReply, timeout=5)
        assert (health.service, health.version, health.instance) == ("grasp", "9.9.9", runtime.instance)
    finally:
        runtime.close()
    deadline = time.monotonic() + 5
    while ("grasp", runtime.instance) in live_services(client) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert ("grasp", runtime.instance) not in live_services(client)
