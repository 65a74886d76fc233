"""The wire contract every rndf process shares: keys, messages, codec, errors, Zenoh helpers."""

from rndf_protocol import keys
from rndf_protocol.codec import MAX_MESSAGE_BYTES, SCHEMA_VERSION, decode, encode
from rndf_protocol.errors import (
    DeadlineExceeded,
    ErrorCode,
    Infeasible,
    Internal,
    InvalidArgument,
    NotFound,
    RndfError,
    Unavailable,
    Unimplemented,
)
from rndf_protocol.messages import Pose

__all__ = [
    "MAX_MESSAGE_BYTES",
    "SCHEMA_VERSION",
    "DeadlineExceeded",
    "ErrorCode",
    "Infeasible",
    "Internal",
    "InvalidArgument",
    "NotFound",
    "Pose",
    "RndfError",
    "Unavailable",
    "Unimplemented",
    "decode",
    "encode",
    "keys",
]
