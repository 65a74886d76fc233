"""RESULTS.md is rendered from the records: the success table puts our cells beside the paper's."""

from __future__ import annotations

import json
import sys

import pytest

from rndf_harness.results import RerunOutcome, plot_success, render, rerun, rerun_commands, save_record, write_results


def _cell(tmp_path, name, **figures):
    base = {"task": "bowl_on_mug", "setting": "upright", "trials": 10, "seed": 0, "method": "rndf", "ablation": "none", "cameras": 4}
    save_record(tmp_path / f"{name}.json", name, {**base, **figures})


def test_success_table_sets_ours_beside_the_paper(tmp_path):
    _cell(tmp_path, "success_a", success_rate=0.6)
    _cell(tmp_path, "success_b", success_rate=0.4, ablation="no_ebm")
    _cell(tmp_path, "success_c", success_rate=0.3, setting="arbitrary", method="patch_match")
    text = render(tmp_path)
    row = next(line for line in text.splitlines() if line.startswith("| bowl_on_mug | upright"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    header = next(line for line in text.splitlines() if line.startswith("| task | setting"))
    columns = [c.strip() for c in header.strip("|").split("|")]
    assert dict(zip(columns, cells, strict=True))["rndf (ours)"] == "60 (10)"
    assert dict(zip(columns, cells, strict=True))["rndf no_ebm (ours)"] == "40 (10)"
    assert dict(zip(columns, cells, strict=True))["R-NDF (paper)"] == "74"
    assert dict(zip(columns, cells, strict=True))["target"] == "95"
    arbitrary = next(line for line in text.splitlines() if line.startswith("| bowl_on_mug | arbitrary"))
    assert "30 (10)" in arbitrary and "| 70 |" in arbitrary
    png = plot_success(tmp_path)
    assert png is not None and png.stat().st_size > 5000
    assert "![success](results/success.png)" in render(tmp_path)
    assert json.loads((tmp_path / "success_a.json").read_text())["command"].startswith("rndf ")


def test_keypoint_noise_has_its_own_curve_not_a_success_column(tmp_path):
    _cell(tmp_path, "success_a", success_rate=0.9)
    _cell(tmp_path, "success_a_noise10", success_rate=0.7, keypoint_noise=0.1)
    _cell(tmp_path, "success_a_noise20", success_rate=0.5, keypoint_noise=0.2)
    write_results(tmp_path, tmp_path / "RESULTS.md")
    text = (tmp_path / "RESULTS.md").read_text()
    assert not any("noise" in line for line in text.splitlines() if line.startswith("| task | setting"))
    assert "| bowl_on_mug | 90 (10) | 70 (10) | 50 (10) |" in text
    assert (tmp_path / "keypoint_noise.png").stat().st_size > 5000
    assert "![keypoint noise](results/keypoint_noise.png)" in text


def test_a_cells_records_over_several_seeds_are_pooled_and_one_seed_twice_is_refused(tmp_path):
    _cell(tmp_path, "success_a", success_rate=0.9)
    _cell(tmp_path, "success_a_seed1", success_rate=0.95, seed=1, trials=20)
    row = next(line for line in render(tmp_path).splitlines() if line.startswith("| bowl_on_mug | upright"))
    assert "| 93.3 (30) |" in row  # (9 + 19) / 30
    _cell(tmp_path, "success_a_again", success_rate=0.5)
    with pytest.raises(ValueError, match=r"success_a_again\.json measures the same cell over the same seed"):
        render(tmp_path)


def test_recordings_are_listed_with_how_to_open_them(tmp_path):
    (tmp_path / "recordings").mkdir()
    (tmp_path / "recordings" / "bowl_on_mug_upright_trial3_failed.rrd").write_bytes(b"rrd")
    text = render(tmp_path)
    assert "[bowl_on_mug_upright_trial3_failed](results/recordings/bowl_on_mug_upright_trial3_failed.rrd)" in text
    assert "rerun FILE.rrd" in text


def test_a_list_of_rows_in_a_record_is_rendered_as_its_own_table(tmp_path):
    rows = [{"clients": 1, "solves_per_s": 1.5}, {"clients": 4, "solves_per_s": 2.25}]
    save_record(tmp_path / "bench.json", "bench", {"p50_s": 0.5, "throughput": {"task": "bowl_on_mug", "rows": rows}})
    lines = render(tmp_path).splitlines()
    assert "| p50_s | 0.5 |" in lines and "| throughput.task | bowl_on_mug |" in lines
    header = lines.index("| clients | solves_per_s |")
    assert lines[header - 2] == "throughput.rows:" and lines[header + 2 : header + 4] == ["| 1 | 1.5 |", "| 4 | 2.25 |"]


def test_rerun_runs_each_records_own_command_and_saves_it_back_over_the_record(tmp_path):
    records = tmp_path / "results"
    elsewhere = tmp_path / "elsewhere.json"
    command = f"rndf dataset --category bowl --samples 2 --split heldout --workers 1 --out {tmp_path / 'data'} --save {elsewhere}"
    (records / "dataset_rate.json").parent.mkdir()
    for name, cmd in [("dataset_rate", command), ("broken", "rndf dataset --category no_such --save x.json")]:
        (records / f"{name}.json").write_text(json.dumps({"title": name, "command": cmd, "date": "then", "figures": {}}))
    jobs = rerun_commands(records, ["*.json"])
    assert [argv[-1] for _, argv in jobs] == [str(records / "broken.json"), str(records / "dataset_rate.json")]
    outcomes = rerun(jobs, lanes=2, log_dir=tmp_path / "logs")
    assert outcomes[records / "broken.json"].exit_code != 0 and "no_such" in (tmp_path / "logs" / "broken.log").read_text()
    assert not outcomes[records / "broken.json"].rewritten
    assert json.loads((records / "broken.json").read_text())["date"] == "then"  # a failed command leaves its record
    assert outcomes[records / "dataset_rate.json"] == RerunOutcome(0, True) and not elsewhere.exists()
    fresh = json.loads((records / "dataset_rate.json").read_text())
    assert fresh["date"] != "then" and fresh["figures"]["samples"] == 2
    assert fresh["command"] == command.replace(str(elsewhere), str(records / "dataset_rate.json"))


def test_rerun_refuses_what_it_cannot_run(tmp_path):
    (tmp_path / "status.json").write_text(json.dumps({"title": "t", "command": "rndf status --json", "date": "d", "figures": {}}))
    with pytest.raises(ValueError, match="saves no record"):
        rerun_commands(tmp_path, ["status.json"])
    with pytest.raises(ValueError, match="no record"):
        rerun_commands(tmp_path, ["success_*"])


def test_rerun_judges_a_record_by_whether_it_was_saved_not_by_the_exit_code(tmp_path):
    """`rndf demo` saves its record and exits 1 when one episode of twenty failed."""
    record = tmp_path / "demo.json"
    record.write_text("{}")
    saves_then_fails = [sys.executable, "-c", f"import pathlib, sys; pathlib.Path({str(record)!r}).write_text('{{}}'); sys.exit(1)"]
    outcomes = rerun([(record, saves_then_fails)], lanes=1, log_dir=tmp_path / "logs")
    assert outcomes[record] == RerunOutcome(1, True)


def test_pick_and_place_records_get_one_row_each_with_their_seeds_objects_and_misses(tmp_path):
    def demo_record(name, command, **figures):
        stages = {f"{s}_ok": "10/10" for s in ("perception", "solve", "grasp", "plan", "pick", "carry", "locate", "place")}
        body = {"task": "mug_on_rack", "episodes": 10, "success_rate": 0.8, **stages, **figures}
        (tmp_path / f"{name}.json").write_text(
            json.dumps({"title": name, "command": command, "date": "2026-12-23 04:00 UTC", "figures": body})
        )

    misses = [
        {"seed": 103, "reason": "place blocked: tracking error 0.100 rad at the end (blocked by contact?)"},
        {"seed": 104, "reason": "failed: hanging"},
    ]
    demo_record("demo_b", "rndf demo --task mug_on_rack --seed 100 --episodes 10 --save docs/results/demo_b.json", misses=misses)
    demo_record(
        "demo_a", "rndf demo --task mug_on_rack --episodes 10 --objects mug=assets/real-meshes/mug --record-dir x", success_rate=0.9
    )
    lines = [line for line in render(tmp_path).splitlines() if line.startswith("| mug_on_rack |")]
    assert lines[0].startswith("| mug_on_rack | in-family | 100-109 | 2026-12-23 | 80 (10) | 10/10")
    assert "place blocked: 1, failed: hanging: 1 | 90 |" in lines[0]
    assert lines[1].startswith("| mug_on_rack | real mug | 0-9 | 2026-12-23 | 90 (10)") and lines[1].endswith("| 85 |")


def test_the_generalisation_table_gives_success_over_the_pairs_that_fit_and_the_refusals_on_each(tmp_path):
    _cell(tmp_path, "success_m", task="mug_on_rack", success_rate=0.9)
    fitting = {"pairs_that_fit": 7, "pairs_known": 10, "success_rate_where_it_fits": 5 / 7}
    _cell(
        tmp_path,
        "success_p",
        task="mug_on_rack",
        success_rate=0.5,
        objects="rack=paper:easy",
        infeasible_verdicts={"fits": 1, "does_not_fit": 2},
        **fitting,
    )
    row = next(line for line in render(tmp_path).splitlines() if line.startswith("| mug_on_rack | rack=paper:easy"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:6] == ["50 (10)", "", "71.4 (7 of 10)", "1 / 2 of 3"]


def test_other_families_have_rows_in_the_generalisation_table_only_and_real_meshes_are_named_by_category(tmp_path):
    _cell(tmp_path, "success_ours", task="bottle_in_container", success_rate=0.99)
    _cell(tmp_path, "success_pen", task="bottle_in_container", success_rate=0.5, objects="container=pen_holder")
    _cell(tmp_path, "success_real", task="bottle_in_container", success_rate=0.8, objects="container=assets/real-meshes/container")
    text = render(tmp_path)
    header = next(line for line in text.splitlines() if line.startswith("| task | setting"))
    assert "pen_holder" not in header and "rndf real container (ours)" in header
    rows = [line for line in text.splitlines() if line.startswith("| bottle_in_container | ")]
    assert any(line.startswith("| bottle_in_container | container=pen_holder | 50 (10)") for line in rows)
    assert any(line.startswith("| bottle_in_container | real container | 80 (10)") for line in rows)
