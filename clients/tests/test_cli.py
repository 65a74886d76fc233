"""The `rndf` dispatcher and the results renderer."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rndf_harness.results import render, save_record

RNDF = str(Path(sys.executable).with_name("rndf"))


def test_every_package_contributes_its_commands():
    out = subprocess.run([RNDF, "--help"], capture_output=True, text=True, check=True).stdout
    for command in ("up", "status", "results", "train", "report", "dataset", "objects", "demo"):
        assert command in out, command


def test_errors_are_one_clear_line_not_a_traceback():
    res = subprocess.run([RNDF, "dataset", "--category", "mug", "--samples", "0"], capture_output=True, text=True)
    assert res.returncode == 1
    assert "samples: must be positive" in res.stderr and "Traceback" not in res.stderr


def test_status_without_a_stack_fails_clearly():
    res = subprocess.run([RNDF, "status", "--connect", "tcp/127.0.0.1:1"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 1 and "UNAVAILABLE" in res.stderr and "Traceback" not in res.stderr


def test_results_render_every_record_with_its_command_and_date(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["rndf", "report", "ndf", "--save", "x.json"])
    save_record(tmp_path / "ndf.json", "NDF quality", {"mug": {"sdf_l1": 1.234, "real": {"sdf_l1": 2.5}}, "rack": {"sdf_l1": 3.0}})
    (tmp_path / "ndf.png").write_bytes(b"\x89PNG")
    (tmp_path / "ndf_training.png").write_bytes(b"\x89PNG")  # another record's plot
    record = json.loads((tmp_path / "ndf.json").read_text())
    assert record["command"] == "rndf report ndf --save x.json" and record["date"].endswith("UTC")
    text = render(tmp_path)
    assert "## NDF quality" in text and "`rndf report ndf --save x.json`" in text
    assert "| mug | 1.234 | 2.5 |" in text and "| rack | 3 |" in text
    assert "results/ndf.png" in text and "results/ndf_training.png" not in text


def test_a_terminated_command_still_runs_its_cleanup():
    """What `rndf demo` relies on to stop the stack it started when it is killed."""
    script = (
        "import time\n"
        "from rndf_client.cli import exit_on_sigterm\n"
        "exit_on_sigterm()\n"
        "try:\n"
        "    print('ready', flush=True)\n"
        "    time.sleep(60)\n"
        "finally:\n"
        "    print('stopped the stack', flush=True)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    proc.terminate()
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 143 and "stopped the stack" in out
