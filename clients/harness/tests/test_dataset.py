"""`rndf dataset`: shard contents, exact SDF in the cloud's frame, atomic and resumable writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rndf_harness.dataset import RAW_POINTS, SDF_QUERIES, DatasetSpec, generate


def test_shards_hold_clouds_and_sdf_in_the_same_frame(tmp_path):
    (shard,) = generate(DatasetSpec("mug", 6, tmp_path, seed=3), workers=1)
    d = np.load(shard)
    assert d["points"].shape == (6, RAW_POINTS, 3) and d["queries"].shape == (6, SDF_QUERIES, 3)
    assert d["sdf"].shape == (6, SDF_QUERIES)
    near = np.abs(d["sdf"][:, : SDF_QUERIES // 2])
    assert np.median(near) < 0.01 and (d["sdf"] < 0).any()
    # the clouds sit on the surface: the SDF queries nearest each cloud point are near zero
    for points, queries, sdf in zip(d["points"], d["queries"], d["sdf"], strict=True):
        nearest = np.argmin(((queries[None] - points[:50, None]) ** 2).sum(-1), axis=1)
        assert np.median(np.abs(sdf[nearest])) < 0.01
    assert "handle_centre" in list(d["keypoint_names"])
    assert not list(tmp_path.rglob("*.tmp*")), "no temporary file may be left behind"


def test_generation_is_deterministic_and_resumable(tmp_path):
    spec = DatasetSpec("rack", 4, tmp_path, seed=1)
    (a,) = generate(spec, workers=1)
    first = Path(a).read_bytes()
    mtime = Path(a).stat().st_mtime_ns
    generate(spec, workers=1)
    assert Path(a).stat().st_mtime_ns == mtime, "a finished shard must not be rewritten"
    Path(a).unlink()
    generate(spec, workers=1)
    assert np.array_equal(np.load(a)["points"], np.load(_tmp_copy(first, tmp_path))["points"])


def _tmp_copy(data: bytes, folder: Path) -> Path:
    path = folder / "copy.npz"
    path.write_bytes(data)
    return path


def test_spec_errors_name_the_field(tmp_path):
    with pytest.raises(ValueError, match="category"):
        DatasetSpec("teapot", 1, tmp_path)
    with pytest.raises(ValueError, match="samples"):
        DatasetSpec("mug", 0, tmp_path)
    with pytest.raises(ValueError, match="split"):
        DatasetSpec("mug", 1, tmp_path, split="validation")
