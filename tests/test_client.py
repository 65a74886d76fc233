"""RelationClient against the running stack: solve, tasks, place-pose subscription (also for a
late subscriber), typed errors, and the README's example run as written."""

from __future__ import annotations

import re
import threading
from pathlib import Path

import numpy as np
import pytest

from rndf_client import AsyncRelationClient, RelationClient
from rndf_protocol import InvalidArgument, NotFound
from rndf_protocol.demos import load_demos
from rndf_protocol.transport import SessionConfig

REPO = Path(__file__).resolve().parents[1]
DEMOS = REPO / "services" / "solver" / "rndf_solver" / "demos"


@pytest.fixture(scope="module")
def client(stack):
    with RelationClient(SessionConfig(connect=(stack.endpoint,)), timeout=120) as c:
        yield c


@pytest.fixture(scope="module")
def clouds():
    _, _, demos = load_demos(DEMOS / "bowl_on_mug")
    return {"A": demos[1].cloud_A, "B": demos[1].cloud_B}


def test_tasks_lists_the_shipped_tasks(client):
    names = {t.name: t for t in client.tasks()}
    assert "bowl_on_mug" in names and names["bowl_on_mug"].categories == {"A": "mug", "B": "bowl"}


def test_solve_and_place_pose_reach_subscribers_late_ones_too(client, clouds, stack):
    got: list = []
    event = threading.Event()
    sub = client.subscribe_place_pose(lambda msg: (got.append(msg), event.set()))
    grasp = np.eye(4)
    grasp[:3, 3] = [0.0, 0.0, 0.05]
    result = client.solve("bowl_on_mug", clouds, grasp=grasp)
    assert result.T_B.matrix.shape == (4, 4) and result.task_version.startswith("bowl_on_mug@")
    assert event.wait(10), "no place pose published"
    assert got[-1].request_id == result.request_id
    np.testing.assert_allclose(got[-1].place_pose.matrix, result.T_B.matrix @ grasp)
    sub.close()
    late: list = []
    with RelationClient(SessionConfig(connect=(stack.endpoint,))) as other:
        other.subscribe_place_pose(late.append).close()
    assert late and late[0].request_id == result.request_id, "a late subscriber must get the last pose"


def test_typed_errors(client, clouds):
    with pytest.raises(NotFound, match="unknown task"):
        client.solve("teapot_on_mug", clouds)
    with pytest.raises(InvalidArgument, match=r"pcs\['B'\]"):
        client.solve("bowl_on_mug", {"A": clouds["A"], "B": np.zeros((0, 3))})
    bad = clouds["A"].copy()
    bad[0, 0] = np.nan
    with pytest.raises(InvalidArgument, match="NaN"):
        client.solve("bowl_on_mug", {"A": bad, "B": clouds["B"]})


def test_async_client(stack, clouds):
    import asyncio

    async def run():
        async with AsyncRelationClient(SessionConfig(connect=(stack.endpoint,)), timeout=120) as c:
            return await c.tasks()

    assert any(t.name == "bowl_on_mug" for t in asyncio.run(run()))


def test_readme_examples_run(stack, monkeypatch):
    text = (REPO / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    monkeypatch.setenv("RNDF_ZENOH_CONNECT", stack.endpoint)
    namespace: dict = {}
    for code in blocks:  # one namespace: later examples build on the first
        exec(compile(code, "README.md", "exec"), namespace)
    assert len(blocks) == 2 and namespace["result"].T_B.matrix.shape == (4, 4)
    assert set(namespace["plan"].transforms) == {"mug", "bowl"} and len(namespace["plan"].steps) == 2
