"""The wire schema as a document for implementers in any language, generated from the message
dataclasses (so it cannot drift from them): every key, every message with its fields, their
types, shapes and units, the array extension, and a decoding example that needs only msgpack.

    python -m rndf_protocol.schema > docs/WIRE.md      (tests/test_wire_doc.py keeps it current)
"""

from __future__ import annotations

import dataclasses
import inspect
import io
import re
import sys
import tokenize
import types
import typing
from typing import get_args, get_origin, get_type_hints

from rndf_protocol import keys, messages
from rndf_protocol.codec import _DTYPES, MAX_MESSAGE_BYTES, SCHEMA_VERSION

_DTYPE_FAMILIES = {"float": "float32 or float64 (`<f4`, `<f8`)", "int": "any integer dtype", "bool": "`|b1`"}


def _field_comments(cls: type) -> dict[str, str]:
    """The trailing `# comment` on each field's line of the dataclass's source (units, meaning)."""
    out: dict[str, str] = {}
    tokens = tokenize.generate_tokens(io.StringIO(inspect.getsource(cls)).readline)
    line_field: dict[int, str] = {}
    for tok in tokens:
        if tok.type == tokenize.NAME and tok.start[1] == 4 and tok.start[0] not in line_field:
            line_field[tok.start[0]] = tok.string
        elif tok.type == tokenize.COMMENT and tok.start[0] in line_field:
            out[line_field[tok.start[0]]] = tok.string.lstrip("# ").strip()
    return out


def _type_name(hint: object) -> str:
    origin = get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(hint) if a is not type(None)]
        return " or ".join(_type_name(a) for a in args) + (" or nil" if len(args) < len(get_args(hint)) else "")
    if origin is list:
        return f"array of {_type_name(get_args(hint)[0])}"
    if origin is dict:
        k, v = get_args(hint)
        return f"map {_type_name(k)} -> {_type_name(v)}"
    if origin is tuple:
        return "array of " + ", ".join(_type_name(a) for a in get_args(hint))
    if hint is type(None):
        return "nil"
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return f"[{hint.__name__}](#{hint.__name__.lower()})"
    return getattr(hint, "__name__", str(hint))


def _shape(field: dataclasses.Field) -> str:
    meta = field.metadata
    if "shape" not in meta:
        return ""
    dims = ", ".join("N" if d is None else str(d) for d in meta["shape"])
    return f"({dims}) {_DTYPE_FAMILIES.get(meta['dtype'], meta['dtype'])}"


def _message_table(cls: type) -> list[str]:
    hints = get_type_hints(cls)
    comments = _field_comments(cls)
    rows = [f"### {cls.__name__}", ""]
    doc = inspect.getdoc(cls)
    if doc and not doc.startswith(f"{cls.__name__}("):
        rows += [doc.splitlines()[0], ""]
    fields = dataclasses.fields(cls)
    if not fields:
        return [*rows, "No fields.", ""]
    rows += ["| field | type | shape, dtype | default | notes |", "|---|---|---|---|---|"]
    for f in fields:
        if f.default is not dataclasses.MISSING:
            default = repr(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            default = repr(f.default_factory()) if f.default_factory in (list, dict) else "(see notes)"
        else:
            default = "required"
        notes = comments.get(f.name, "").replace("|", "\\|")
        rows.append(f"| `{f.name}` | {_type_name(hints[f.name])} | {_shape(f)} | {default} | {notes} |")
    return [*rows, ""]


def _messages() -> list[type]:
    """Every dataclass of the contract, in the order the module defines them."""
    members = [obj for _, obj in inspect.getmembers(messages, inspect.isclass) if dataclasses.is_dataclass(obj)]
    members = [m for m in members if m.__module__ == messages.__name__]
    return sorted(members, key=lambda m: inspect.getsourcelines(m)[1])


def reply_type(request: type) -> type | None:
    """A verb's reply type: its request's name with Reply for Request (ExecuteRequest -> ExecuteReply)."""
    return getattr(messages, re.sub(r"Request$", "Reply", request.__name__), None)


# as `ruff format` writes it (it formats the Python in docs/ too)
DECODE_EXAMPLE = """```python
import msgpack, numpy as np, zenoh


def ext_hook(code, data):  # ext type 1: an ndarray
    dtype, shape, raw = msgpack.unpackb(data, raw=False)
    return np.frombuffer(raw, dtype=np.dtype(dtype)).reshape(shape)


def on_sample(sample):
    msg = msgpack.unpackb(bytes(sample.payload), ext_hook=ext_hook, raw=False)
    assert msg["kind"] == "PlacePose" and msg["schema"].split(".")[0] == "1"
    T_B = msg["T_B"]["matrix"]  # 4x4 float64: move B by this, in msg["T_B"]["frame"]
    print(msg["task"], msg["request_id"], T_B[:3, 3])


session = zenoh.open(zenoh.Config.from_json5('{"mode": "client", "connect": {"endpoints": ["tcp/127.0.0.1:7447"]}}'))
session.declare_subscriber("rndf/place_pose", on_sample)
```"""


def document() -> str:
    lines = [
        "# The rndf wire schema",
        "",
        "Generated from `protocol/rndf_protocol/messages.py` by `python -m rndf_protocol.schema > docs/WIRE.md`;",
        "a test fails when it is out of date. Everything here is what a robot written in any language",
        "needs to talk to rndf: Zenoh for transport, msgpack for the bytes.",
        "",
        "## Encoding",
        "",
        f'- Every message is a msgpack map `{{"schema": "{SCHEMA_VERSION}", "kind": <message name>, ...fields}}`;',
        "  a reader checks the schema's major version and the kind. Field names and types are below; a",
        "  field with a default may be left out. Nested messages are maps of their fields (no `schema`, no `kind`).",
        "- Arrays are msgpack extension type 1 whose data is itself msgpack: `[dtype, shape, raw]`, with",
        "  `dtype` a numpy type string (" + ", ".join(f"`{d}`" for d in sorted(_DTYPES)) + "),",
        "  `shape` a list of non-negative ints and `raw` the little-endian, C-order bytes. A byte count that",
        "  does not match the shape is refused.",
        "- Poses are `Pose` maps: a 4x4 homogeneous float64 `matrix`, row-major, mapping the child frame",
        "  into `frame` (`world` is the robot base). No quaternions travel. Lengths are metres, angles radians.",
        f"- A message is at most {MAX_MESSAGE_BYTES // (1024 * 1024)} MiB.",
        "- Errors come back as a Zenoh error reply carrying an `ErrorReply` (`code`: INVALID_ARGUMENT,",
        "  NOT_FOUND, UNAVAILABLE, DEADLINE_EXCEEDED, INTERNAL; `message`: what to do about it).",
        "",
        "## Keys",
        "",
        "| key | request | reply |",
        "|---|---|---|",
    ]
    for key, request in messages.REQUEST_TYPES.items():
        reply = reply_type(request)
        lines.append(
            f"| `{keys.PREFIX}/{key}` (queryable) | [{request.__name__}](#{request.__name__.lower()}) | "
            + (f"[{reply.__name__}](#{reply.__name__.lower()})" if reply else "")
            + " |"
        )
    lines += [
        f"| `{keys.PREFIX}/<service>/health` (queryable), each of {', '.join(keys.SERVICES)} | [HealthRequest](#healthrequest) | [HealthReply](#healthreply) |",
        f"| `{keys.PREFIX}/<service>/instance/<instance>/<verb>` (queryable) | as the verb | as the verb: one replica's own key |",
        f"| `{keys.PLACE_POSE}` (publication; a query on it returns the last one) | | [PlacePose](#placepose) |",
        f"| `{keys.PREFIX}/alive/<service>/<instance>` (liveliness token) | | |",
        "",
        "## Reading `rndf/place_pose` with msgpack alone",
        "",
        DECODE_EXAMPLE,
        "",
        "## Messages",
        "",
    ]
    for cls in _messages():
        lines += _message_table(cls)
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":
    sys.stdout.write(document())
