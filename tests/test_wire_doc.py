"""docs/WIRE.md is the wire schema as generated from the messages, and its decoding example works
with msgpack alone on what the codec writes."""

from __future__ import annotations

import re
from pathlib import Path

import msgpack
import numpy as np

from rndf_protocol.codec import encode
from rndf_protocol.messages import PlacePose, Pose
from rndf_protocol.schema import document

WIRE = Path(__file__).resolve().parents[1] / "docs" / "WIRE.md"


def test_the_wire_document_is_current():
    assert WIRE.read_text() == document(), "docs/WIRE.md is stale: python -m rndf_protocol.schema > docs/WIRE.md"


def test_the_documented_place_pose_decoding_needs_only_msgpack():
    example = re.search(r"```python\n(.*?)```", WIRE.read_text(), re.S).group(1)
    ext_hook_source = example[example.index("def ext_hook") : example.index("def on_sample")]
    scope: dict = {"msgpack": msgpack, "np": np}
    exec(ext_hook_source, scope)  # the document's own function, as a robot would copy it
    T = np.eye(4)
    T[:3, 3] = [0.5, -0.1, 0.8]
    payload = encode(PlacePose("mug_on_rack", Pose(T), "world", "req-7", 1.7e9, "task@1", "ndf@2"))
    msg = msgpack.unpackb(payload, ext_hook=scope["ext_hook"], raw=False)
    assert msg["kind"] == "PlacePose" and msg["schema"].split(".")[0] == "1"
    np.testing.assert_array_equal(msg["T_B"]["matrix"], T)
    assert msg["task"] == "mug_on_rack" and msg["request_id"] == "req-7"
