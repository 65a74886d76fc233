"""`rndf demo` against the running stack: every stage through the services, a JSON outcome with
per-stage times, and a Rerun recording that rerun's own reader opens with the expected entities."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

from rerun.chunk import RrdReader

RNDF = str(Path(sys.executable).with_name("rndf"))


def _episode(stack, record_dir: Path) -> tuple[subprocess.CompletedProcess, dict]:
    out = subprocess.run(
        [RNDF, "demo", "--task", "bowl_on_mug", "--seed", "1", "--json", "--connect", stack.endpoint, "--record-dir", str(record_dir)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    return out, json.loads(out.stdout.strip().splitlines()[-1])


def _outcome(result: dict) -> dict:
    """What the simulated robot did, without the stages' wall-clock seconds."""
    return {**result, "stages": [{k: v for k, v in stage.items() if k != "seconds"} for stage in result["stages"]]}


def test_demo_episode_runs_every_stage_and_records_it(stack, tmp_path):
    out, result = _episode(stack, tmp_path)
    stages = [s["stage"] for s in result["stages"]]
    assert stages[:4] == ["scene", "capture", "perception", "solve"], result
    assert all(s["ok"] for s in result["stages"][:4]) and all(s["seconds"] >= 0 for s in result["stages"])
    assert isinstance(result["success"], bool) and result["reason"]
    assert out.returncode == (0 if result["success"] else 1)
    entities = set(RrdReader(tmp_path / "bowl_on_mug_seed1.rrd").store().schema().entity_paths())
    assert {"/world/clouds/A", "/world/clouds/B", "/world/clouds/B_solved", "/world/poses/T_B", "/episode/log"} <= entities


def test_the_same_episode_again_does_the_same(stack, tmp_path):
    """The episode above, run again on the same stack (after it, so every service has state from
    it): the same solve, grasp, motions and verdict, to the bit. Nothing the robot does depends
    on the wall clock or on what ran before."""
    first, second = (_episode(stack, tmp_path / str(k))[1] for k in range(2))
    assert _outcome(first) == _outcome(second)
    assert first["T_B"] is not None and len(first["stages"]) >= 6, first


def test_services_share_one_rerun_recording(stack):
    """After the episode above, every service that handled a request has logged it into the same
    recording (application "rndf", one recording id), readable by rerun's own reader."""
    warnings.filterwarnings("ignore", message="RRD file has no footer")
    seen, ids = set(), set()
    for service in ("perception", "descriptor", "solver", "grasp", "planner"):
        path = stack.viz_dir / f"{service}.rrd"
        assert path.exists(), f"{service} wrote no recording"
        reader = RrdReader(path)  # still being written: no footer yet, so read it as a stream
        ids |= {(e.application_id, e.recording_id) for e in reader.recordings()}
        seen |= set(reader.stream().collect().schema().entity_paths())
    assert len(ids) == 1 and next(iter(ids))[0] == "rndf", f"services recorded into different recordings: {ids}"
    assert {
        "/perception/segment/reply/clouds/A",
        "/descriptor/localize/reply/poses/0",
        "/solver/solve/reply/T_B",
        "/grasp/propose/reply/grasps/0/pose",
        "/solver/solve/reply/timings/stage_A_s",
    } <= seen, sorted(seen)[:40]
