"""`rndf demo` against the running stack: every stage through the services, a JSON outcome with
per-stage times, and a Rerun recording that rerun's own reader opens with the expected entities."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rerun.chunk import RrdReader

RNDF = str(Path(sys.executable).with_name("rndf"))


def test_demo_episode_runs_every_stage_and_records_it(stack, tmp_path):
    out = subprocess.run(
        [RNDF, "demo", "--task", "bowl_on_mug", "--seed", "1", "--json", "--connect", stack.endpoint, "--record-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    result = json.loads(out.stdout.strip().splitlines()[-1])
    stages = [s["stage"] for s in result["stages"]]
    assert stages[:4] == ["scene", "capture", "perception", "solve"], result
    assert all(s["ok"] for s in result["stages"][:4]) and all(s["seconds"] >= 0 for s in result["stages"])
    assert isinstance(result["success"], bool) and result["reason"]
    assert out.returncode == (0 if result["success"] else 1)
    entities = set(RrdReader(tmp_path / "bowl_on_mug_seed1.rrd").store().schema().entity_paths())
    assert {"/world/clouds/A", "/world/clouds/B", "/world/clouds/B_solved", "/world/poses/T_B", "/episode/log"} <= entities
