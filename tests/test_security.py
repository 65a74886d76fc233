"""The secure router (deploy/zenoh/secure): only the solver may serve rndf/solver/** and publish
rndf/place_pose; an authenticated client can ask but cannot serve a fake solver or publish a
place pose; a session with a wrong password is refused."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from rndf_protocol import Unavailable, decode, encode, keys
from rndf_protocol.messages import HealthReply, HealthRequest, PlacePose, Pose
from rndf_protocol.transport import Server, call

SECURE = Path(__file__).resolve().parents[1] / "deploy" / "zenoh" / "secure"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _client(endpoint: str, user: str, password: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return zenoh.open(conf)


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    endpoint = f"tcp/127.0.0.1:{_port()}"
    conf = zenoh.Config.from_file(str(SECURE / "router.json5"))
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(SECURE / "credentials.txt")))
    session = zenoh.open(conf)
    yield endpoint
    session.close()


def _creds(user: str) -> str:
    return next(
        line.split(":", 1)[1].strip() for line in (SECURE / "credentials.txt").read_text().splitlines() if line.startswith(user + ":")
    )


def _health(service: str):
    return lambda _: HealthReply(service, "x", "1", 0.0)


def test_solver_serves_and_publishes_clients_ask_and_listen(router):
    solver = _client(router, "solver", _creds("solver"))
    client = _client(router, "client", _creds("client"))
    try:
        server = Server(solver)
        server.serve(keys.health("solver"), HealthRequest, _health("solver"))
        got = []
        sub = client.declare_subscriber(keys.PLACE_POSE, lambda s: got.append(decode(s.payload.to_bytes(), PlacePose)))
        time.sleep(0.5)
        assert call(client, keys.health("solver"), HealthRequest(), HealthReply, timeout=5).service == "solver"
        # through a declared publisher, as the solver service publishes: it sends only to the
        # subscribers it has heard of, so the router must tell it of them
        solver.declare_publisher(keys.PLACE_POSE).put(encode(PlacePose("t", Pose(np.eye(4)), "world", "r1", 0.0, "v", "m")))
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
        assert got and got[0].request_id == "r1"
        sub.undeclare()
        server.close()
    finally:
        solver.close()
        client.close()


def test_client_cannot_serve_a_fake_solver_or_publish(router):
    intruder = _client(router, "client", _creds("client"))
    victim = _client(router, "client", _creds("client"))
    try:
        fake = Server(intruder)
        fake.serve(keys.health("solver"), HealthRequest, _health("fake"))
        heard = threading.Event()
        sub = victim.declare_subscriber(keys.PLACE_POSE, lambda s: heard.set())
        time.sleep(0.5)
        with pytest.raises(Unavailable):
            call(victim, keys.health("solver"), HealthRequest(), HealthReply, timeout=2)
        intruder.put(keys.PLACE_POSE, encode(PlacePose("t", Pose(np.eye(4)), "world", "forged", 0.0, "v", "m")))
        assert not heard.wait(1.5), "a client's forged place pose reached a subscriber"
        sub.undeclare()
        fake.close()
    finally:
        intruder.close()
        victim.close()


def test_wrong_password_is_refused(router):
    with pytest.raises(zenoh.ZError):
        _client(router, "client", "not-the-password")


def test_processes_log_in_from_their_environment(router, monkeypatch, tmp_path):
    """What compose's secure variant sets (RNDF_ZENOH_USER + a password file) is how a process
    logs in; the same user with a wrong password is refused."""
    from rndf_protocol.transport import SessionConfig, open_session

    secret = tmp_path / "client"
    secret.write_text(_creds("client") + "\n")
    monkeypatch.setenv("RNDF_ZENOH_CONNECT", router)
    monkeypatch.setenv("RNDF_ZENOH_USER", "client")
    monkeypatch.setenv("RNDF_ZENOH_PASSWORD_FILE", str(secret))
    config = SessionConfig.from_env()
    assert config.user == "client" and "client-secret" not in repr(config)
    session = open_session(config)
    session.close()
    secret.write_text("wrong\n")
    with pytest.raises((zenoh.ZError, Unavailable)):
        open_session(SessionConfig.from_env())
    with pytest.raises(ValueError, match="both or neither"):
        SessionConfig(user="client")
