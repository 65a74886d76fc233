"""The wire contract: golden bytes per message type, round trips, and validation.

Golden files live in protocol/tests/golden/<Kind>.msgpack. After an intended change to a message,
regenerate them with `RNDF_REGEN_GOLDEN=1 .venv/bin/python -m pytest protocol/tests/test_codec.py`
and bump SCHEMA_VERSION's major number if old peers can no longer read the new bytes.
"""

from __future__ import annotations

import os
from pathlib import Path

import msgpack
import numpy as np
import pytest
from examples import assert_equal, example, message_types

from rndf_protocol import MAX_MESSAGE_BYTES, InvalidArgument, Pose, decode, encode
from rndf_protocol.messages import DescriptorsRequest, EncodeRequest, HealthRequest, SolveRequest

GOLDEN = Path(__file__).with_name("golden")
TYPES = message_types()


def test_every_message_type_has_an_example():
    assert len(TYPES) >= 30
    assert {t.__name__ for t in TYPES} >= {"SolveRequest", "SolveReply", "LocalizeRequest", "PlacePose", "ErrorReply"}


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_golden_bytes(cls):
    data = encode(example(cls))
    path = GOLDEN / f"{cls.__name__}.msgpack"
    if os.environ.get("RNDF_REGEN_GOLDEN"):
        path.write_bytes(data)
    assert path.exists(), f"no golden file for {cls.__name__}: regenerate (see module docstring)"
    golden = path.read_bytes()
    assert data == golden, f"{cls.__name__} encodes differently from its golden file"
    assert_equal(decode(golden, cls), example(cls))


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_round_trip_keeps_dtypes_and_shapes(cls):
    msg = example(cls, seed=7)
    assert_equal(decode(encode(msg), cls), msg)


def test_arrays_are_little_endian_and_exact():
    big = np.arange(12, dtype=">f8").reshape(4, 3)
    out = decode(encode(EncodeRequest("mug", big)), EncodeRequest)
    assert out.points.dtype == np.dtype("<f8")
    np.testing.assert_array_equal(out.points, big)


def test_wrong_kind_is_refused():
    with pytest.raises(InvalidArgument, match="expected a SolveRequest"):
        decode(encode(HealthRequest()), SolveRequest)


def test_incompatible_schema_is_refused():
    body = msgpack.unpackb(encode(HealthRequest()))
    body["schema"] = "2.0"
    with pytest.raises(InvalidArgument, match="schema version"):
        decode(msgpack.packb(body), HealthRequest)


def test_wrong_shape_names_the_field():
    msg = encode(DescriptorsRequest("mug", np.zeros((5, 3), np.float32), np.zeros((4, 2), np.float32)))
    with pytest.raises(InvalidArgument, match=r"queries: expected shape \(N, 3\)"):
        decode(msg, DescriptorsRequest)


def test_nan_is_refused():
    pts = np.zeros((5, 3), np.float32)
    pts[2, 1] = np.nan
    with pytest.raises(InvalidArgument, match="points: contains NaN"):
        decode(encode(EncodeRequest("mug", pts)), EncodeRequest)


def test_wrong_scalar_type_names_the_field():
    body = msgpack.unpackb(encode(SolveRequest("t", {"A": np.zeros((3, 3))})))
    body["solutions"] = "three"
    with pytest.raises(InvalidArgument, match="solutions: expected an integer"):
        decode(msgpack.packb(body), SolveRequest)


def test_missing_field_names_it():
    body = msgpack.unpackb(encode(EncodeRequest("mug", np.zeros((3, 3)))))
    del body["points"]
    with pytest.raises(InvalidArgument, match="points: required field missing"):
        decode(msgpack.packb(body), EncodeRequest)


def test_forged_array_length_is_refused():
    forged = msgpack.ExtType(1, msgpack.packb(["<f4", [1000, 3], b"\x00" * 12]))
    data = msgpack.packb({"schema": "1.0", "kind": "EncodeRequest", "category": "mug", "points": forged})
    with pytest.raises(InvalidArgument, match="do not match shape"):
        decode(data, EncodeRequest)


def test_object_dtype_is_refused():
    forged = msgpack.ExtType(1, msgpack.packb(["|O", [1], b"\x00" * 8]))
    data = msgpack.packb({"schema": "1.0", "kind": "EncodeRequest", "category": "mug", "points": forged})
    with pytest.raises(InvalidArgument, match="not allowed"):
        decode(data, EncodeRequest)


def test_non_rigid_pose_is_refused():
    with pytest.raises(InvalidArgument, match="not a rigid transform"):
        Pose(np.diag([2.0, 1, 1, 1]))
    body = msgpack.unpackb(encode(example(SolveRequest)))
    body["grasp"]["matrix"] = msgpack.ExtType(1, msgpack.packb(["<f8", [4, 4], np.diag([1.0, 1, -1, 1]).tobytes()]))
    with pytest.raises(InvalidArgument, match="not a rigid transform"):
        decode(msgpack.packb(body), SolveRequest)


def test_oversized_message_is_refused_both_ways():
    with pytest.raises(InvalidArgument, match="exceeds"):
        encode(EncodeRequest("mug", np.zeros((MAX_MESSAGE_BYTES // 24 + 10, 3), np.float64)))
    with pytest.raises(InvalidArgument, match="exceeds"):
        decode(b"\x00" * (MAX_MESSAGE_BYTES + 1), EncodeRequest)
