"""A deterministic example instance of every message type, built from the type hints."""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, get_args, get_origin, get_type_hints

import numpy as np

from rndf_protocol import messages
from rndf_protocol.messages import Pose


def message_types() -> list[type]:
    return [
        obj
        for obj in vars(messages).values()
        if isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == messages.__name__
    ]


def _example(tp: Any, meta: typing.Mapping, seed: int) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return _example(next(a for a in get_args(tp) if a is not type(None)), meta, seed)
    if tp is np.ndarray:
        shape = tuple(2 if s is None else s for s in meta.get("shape", (2,)))
        rng = np.random.default_rng(seed)
        if meta.get("dtype") == "int":
            return rng.integers(0, 5, shape).astype(np.int32)
        if meta.get("dtype") == "bool":
            return rng.random(shape) > 0.5
        return rng.normal(size=shape).astype(np.float32)
    if tp is Pose:
        m = np.eye(4)
        m[:3, 3] = [0.1, -0.2, 0.3]
        return Pose(m, "world")
    if dataclasses.is_dataclass(tp):
        return example(tp, seed)
    if origin is list:
        return [_example(get_args(tp)[0], meta, seed + 1)]
    if origin is dict:
        return {"A": _example(get_args(tp)[1], meta, seed + 2)}
    return {str: "x", int: 3, float: 0.5, bool: True, bytes: b"\x01"}[tp]


def example(cls: type, seed: int = 0) -> Any:
    if cls is Pose:
        return _example(Pose, {}, seed)
    hints = get_type_hints(cls)
    return cls(**{f.name: _example(hints[f.name], f.metadata, seed + i) for i, f in enumerate(dataclasses.fields(cls))})


def assert_equal(a: Any, b: Any) -> None:
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b)
        for f in dataclasses.fields(a):
            assert_equal(getattr(a, f.name), getattr(b, f.name))
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_equal(a[k], b[k])
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_equal(x, y)
    else:
        assert a == b, (a, b)
