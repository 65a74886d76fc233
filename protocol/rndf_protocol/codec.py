"""msgpack codec for rndf messages: typed dataclasses <-> bytes, validated on decode.

Arrays travel as msgpack ext type 1 holding [dtype, shape, raw little-endian bytes]; the decoder
checks the dtype against a whitelist and the byte count against the shape, so a truncated or
forged array is an InvalidArgument, never a numpy crash. Nothing is ever unpickled.

Every message is a map {"schema": SCHEMA_VERSION, "kind": <type name>, ...fields}. Decoding
checks the schema's major version, the kind, and every field against the dataclass's type hints
(arrays also against the `shape`/`dtype` given in the field's metadata).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

import msgpack
import numpy as np

from rndf_protocol.errors import InvalidArgument

SCHEMA_VERSION = "1.0"
MAX_MESSAGE_BYTES = 64 * 1024 * 1024
_ARRAY_EXT = 1
_DTYPES = {np.dtype(t).str: np.dtype(t) for t in ("<f4", "<f8", "<i4", "<i8", "<u4", "|u1", "|b1", "<i2", "<u2")}

M = TypeVar("M")


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        if arr.dtype.byteorder == ">":
            arr = arr.astype(arr.dtype.newbyteorder("<"))
        if arr.dtype.str not in _DTYPES:
            raise TypeError(f"array dtype {arr.dtype} cannot go on the wire")
        return msgpack.ExtType(_ARRAY_EXT, msgpack.packb([arr.dtype.str, list(arr.shape), arr.tobytes()]))
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code != _ARRAY_EXT:
        raise InvalidArgument(f"unknown msgpack extension type {code}")
    try:
        dtype_str, shape, raw = msgpack.unpackb(data, raw=False)
    except Exception as exc:
        raise InvalidArgument(f"malformed array: {exc}") from None
    dtype = _DTYPES.get(dtype_str) if isinstance(dtype_str, str) else None
    if dtype is None:
        raise InvalidArgument(f"array dtype {dtype_str!r} not allowed")
    if not isinstance(shape, list) or not all(isinstance(d, int) and d >= 0 for d in shape) or len(shape) > 8:
        raise InvalidArgument(f"malformed array shape {shape!r}")
    if not isinstance(raw, bytes) or len(raw) != int(np.prod(shape, dtype=np.int64)) * dtype.itemsize:
        raise InvalidArgument(f"array bytes do not match shape {shape} of {dtype}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape).copy()


def _to_wire(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_wire(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {k: _to_wire(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_wire(v) for v in value]
    return value


def encode(message: Any) -> bytes:
    body = _to_wire(message)
    body = {"schema": SCHEMA_VERSION, "kind": type(message).__name__, **body}
    data = msgpack.packb(body, default=_default, use_bin_type=True)
    if len(data) > MAX_MESSAGE_BYTES:
        raise InvalidArgument(f"message of {len(data)} bytes exceeds the {MAX_MESSAGE_BYTES}-byte limit")
    return data


def _check_array(name: str, value: Any, meta: typing.Mapping) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise InvalidArgument(f"{name}: expected an array, got {type(value).__name__}")
    shape = meta.get("shape")
    if shape is not None:
        if value.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, value.shape, strict=True)):
            want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
            raise InvalidArgument(f"{name}: expected shape {want}, got {value.shape}")
    kind = meta.get("dtype")
    if kind == "float" and value.dtype.kind != "f":
        raise InvalidArgument(f"{name}: expected floating point, got {value.dtype}")
    if kind == "int" and value.dtype.kind not in "iu":
        raise InvalidArgument(f"{name}: expected integers, got {value.dtype}")
    if kind == "bool" and value.dtype.kind != "b":
        raise InvalidArgument(f"{name}: expected booleans, got {value.dtype}")
    if value.dtype.kind == "f" and meta.get("finite", True) and not np.isfinite(value).all():
        raise InvalidArgument(f"{name}: contains NaN or infinite values")
    return value


def _convert(name: str, tp: Any, value: Any, meta: typing.Mapping) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(name, option, value, meta)
            except InvalidArgument as exc:
                errors.append(exc.message)
        raise InvalidArgument(errors[0] if len(errors) == 1 else f"{name}: no variant matches ({'; '.join(errors)})")
    if tp is Any:
        return value
    if tp is np.ndarray:
        return _check_array(name, value, meta)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise InvalidArgument(f"{name}: expected a map for {tp.__name__}, got {type(value).__name__}")
        return _build(tp, value, prefix=f"{name}.")
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise InvalidArgument(f"{name}: expected a list, got {type(value).__name__}")
        (item_tp, *_rest) = get_args(tp) or (Any,)
        return [_convert(f"{name}[{i}]", item_tp, v, meta) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise InvalidArgument(f"{name}: expected a map, got {type(value).__name__}")
        key_tp, val_tp = get_args(tp) or (Any, Any)
        out = {}
        for k, v in value.items():
            if key_tp is str and not isinstance(k, str):
                raise InvalidArgument(f"{name}: map keys must be strings")
            out[k] = _convert(f"{name}[{k!r}]", val_tp, v, meta)
        return out
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InvalidArgument(f"{name}: expected a number, got {type(value).__name__}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InvalidArgument(f"{name}: expected an integer, got {type(value).__name__}")
        return value
    if tp in (str, bool, bytes):
        if not isinstance(value, tp):
            raise InvalidArgument(f"{name}: expected {tp.__name__}, got {type(value).__name__}")
        return value
    raise InvalidArgument(f"{name}: unsupported field type {tp!r}")


_HINTS: dict[type, dict[str, Any]] = {}


def _build(cls: type[M], body: dict, prefix: str = "") -> M:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in body:
            kwargs[f.name] = _convert(prefix + f.name, hints[f.name], body[f.name], f.metadata)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise InvalidArgument(f"{prefix}{f.name}: required field missing")
    try:
        return cls(**kwargs)
    except InvalidArgument:
        raise
    except (ValueError, TypeError) as exc:
        raise InvalidArgument(f"{prefix.rstrip('.') or cls.__name__}: {exc}") from None


def decode(data: bytes, cls: type[M]) -> M:
    """bytes -> instance of `cls`, or InvalidArgument naming what is wrong (never another error)."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InvalidArgument(f"payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise InvalidArgument(f"message of {len(data)} bytes exceeds the {MAX_MESSAGE_BYTES}-byte limit")
    try:
        body = msgpack.unpackb(bytes(data), raw=False, ext_hook=_ext_hook, strict_map_key=True)
    except InvalidArgument:
        raise
    except Exception as exc:  # msgpack raises many types on garbage; all mean the same to a caller
        raise InvalidArgument(f"not a valid msgpack message: {type(exc).__name__}: {exc}") from None
    if not isinstance(body, dict):
        raise InvalidArgument(f"message must be a map, got {type(body).__name__}")
    schema = body.pop("schema", None)
    if not isinstance(schema, str) or schema.split(".")[0] != SCHEMA_VERSION.split(".")[0]:
        raise InvalidArgument(f"schema version {schema!r} is not compatible with {SCHEMA_VERSION}")
    kind = body.pop("kind", None)
    if kind != cls.__name__:
        raise InvalidArgument(f"expected a {cls.__name__} message, got {kind!r}")
    return _build(cls, body)
