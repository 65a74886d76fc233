"""Every decoder, fed random, truncated or corrupted bytes, raises InvalidArgument and nothing else."""

from __future__ import annotations

import pytest
from examples import example, message_types
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rndf_protocol import InvalidArgument, decode, encode

TYPES = message_types()
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def _decode_only_typed_errors(data: bytes, cls: type) -> None:
    try:
        decode(data, cls)
    except InvalidArgument:
        pass


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@SETTINGS
@given(data=st.binary(max_size=512))
def test_random_bytes(cls, data):
    _decode_only_typed_errors(data, cls)


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@SETTINGS
@given(cut=st.floats(0.0, 1.0, exclude_max=True))
def test_truncated_messages(cls, cut):
    data = encode(example(cls))
    truncated = data[: int(len(data) * cut)]
    with pytest.raises(InvalidArgument):
        decode(truncated, cls)


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@SETTINGS
@given(st.data())
def test_corrupted_messages(cls, data):
    raw = bytearray(encode(example(cls)))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    _decode_only_typed_errors(bytes(raw), cls)
