"""Demonstration files: round trip, and every flaw named."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rndf_protocol import InvalidArgument
from rndf_protocol.demos import load_demos, save_demos
from rndf_protocol.messages import Demo, Pose


def _demo(keypoint=True) -> Demo:
    rng = np.random.default_rng(0)
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    return Demo(rng.normal(size=(100, 3)), rng.normal(size=(80, 3)), Pose(T), np.zeros(3) if keypoint else None)


def test_round_trip(tmp_path):
    save_demos(tmp_path, "t", {"A": "rack", "B": "mug"}, [_demo(), _demo(False)])
    task, cats, demos = load_demos(tmp_path)
    assert task == "t" and cats == {"A": "rack", "B": "mug"} and len(demos) == 2
    np.testing.assert_allclose(demos[0].T_B.matrix[:3, 3], [0.1, 0.2, 0.3])
    assert demos[1].keypoint is None
    assert not list(tmp_path.glob(".*tmp*"))


def test_flaws_are_named(tmp_path):
    with pytest.raises(InvalidArgument, match=r"no task\.json"):
        load_demos(tmp_path)
    save_demos(tmp_path, "t", {"A": "rack", "B": "mug"}, [_demo(False)])
    with pytest.raises(InvalidArgument, match="keypoint"):
        load_demos(tmp_path)
    np.savez(tmp_path / "demo_001.npz", cloud_A=np.zeros((5, 3)), cloud_B=np.zeros((50, 3)), T_B=np.eye(4), keypoint=np.zeros(3))
    with pytest.raises(InvalidArgument, match=r"demo_001.npz: cloud_A: expected an \(N >= 32, 3\)"):
        load_demos(tmp_path)
    np.savez(
        tmp_path / "demo_001.npz", cloud_A=np.zeros((50, 3)), cloud_B=np.zeros((50, 3)), T_B=np.diag([1.0, 1, 2, 1]), keypoint=np.zeros(3)
    )
    with pytest.raises(InvalidArgument, match="rigid"):
        load_demos(tmp_path)
    (tmp_path / "demo_001.npz").write_bytes(b"garbage")
    with pytest.raises(InvalidArgument, match="unreadable"):
        load_demos(tmp_path)
    (tmp_path / "task.json").write_text(json.dumps({"task": "t", "categories": {"A": "rack"}}))
    with pytest.raises(InvalidArgument, match="categories"):
        load_demos(tmp_path)
