"""`python -m rndf_protocol.health SERVICE`: exit 0 when the service answers its health check.
Used by container healthchecks; reads the same ZENOH_CONFIG / RNDF_ZENOH_CONNECT as services."""

from __future__ import annotations

import sys

from rndf_protocol import RndfError, keys
from rndf_protocol.messages import HealthReply, HealthRequest
from rndf_protocol.transport import call, open_session


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or args[0] not in keys.SERVICES:
        print(f"usage: python -m rndf_protocol.health {{{','.join(keys.SERVICES)}}}", file=sys.stderr)
        return 2
    try:
        session = open_session()
        try:
            reply = call(session, keys.health(args[0]), HealthRequest(), HealthReply, timeout=3.0)
        finally:
            session.close()
    except RndfError as exc:
        print(exc, file=sys.stderr)
        return 1
    return 0 if reply.ok else 1


if __name__ == "__main__":
    sys.exit(main())
