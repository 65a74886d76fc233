"""Error codes on the wire and the typed exceptions a caller gets for them."""

from __future__ import annotations

from enum import StrEnum


class ErrorCode(StrEnum):
    INVALID_ARGUMENT = "INVALID_ARGUMENT"
    NOT_FOUND = "NOT_FOUND"
    UNAVAILABLE = "UNAVAILABLE"
    DEADLINE_EXCEEDED = "DEADLINE_EXCEEDED"
    UNIMPLEMENTED = "UNIMPLEMENTED"
    INFEASIBLE = "INFEASIBLE"
    INTERNAL = "INTERNAL"


class RndfError(Exception):
    """Base of every error rndf raises across a process boundary."""

    code: ErrorCode = ErrorCode.INTERNAL

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return f"{self.code.value}: {self.message}"


class InvalidArgument(RndfError, ValueError):
    code = ErrorCode.INVALID_ARGUMENT


class NotFound(RndfError):
    code = ErrorCode.NOT_FOUND


class Unavailable(RndfError):
    code = ErrorCode.UNAVAILABLE


class DeadlineExceeded(RndfError):
    code = ErrorCode.DEADLINE_EXCEEDED


class Unimplemented(RndfError):
    code = ErrorCode.UNIMPLEMENTED


class Infeasible(RndfError):
    """The request is well formed but no placement can work with these objects (a handle's hole
    narrower than the peg it would hang on); the message says why. Retrying will not help."""

    code = ErrorCode.INFEASIBLE


class Internal(RndfError):
    code = ErrorCode.INTERNAL


ERROR_TYPES: dict[ErrorCode, type[RndfError]] = {
    cls.code: cls for cls in (InvalidArgument, NotFound, Unavailable, DeadlineExceeded, Unimplemented, Infeasible, Internal)
}


def error_from_code(code: str, message: str) -> RndfError:
    try:
        return ERROR_TYPES[ErrorCode(code)](message)
    except ValueError:
        return Internal(f"unknown error code {code!r}: {message}")
