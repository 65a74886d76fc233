"""`rndf`: a thin dispatcher. Each installed rndf package adds its own subcommands through the
`rndf.commands` entry-point group, so a client-only install has only the client's commands."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from importlib.metadata import entry_points


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rndf", description="relational rearrangement with R-NDF, as services")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for ep in sorted(entry_points(group="rndf.commands"), key=lambda e: e.name):
        ep.load()(sub)
    return parser


def exit_on_sigterm() -> None:
    """SIGTERM raises SystemExit(143) instead of ending the process at once, so a command's
    `finally` still runs: `rndf demo` stops the stack it started (its services run in sessions
    of their own and outlived a killed demo)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda signum, _: sys.exit(128 + signum))


def main(argv: list[str] | None = None) -> int:
    exit_on_sigterm()
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # a person reads this: one line, not a traceback
        from rndf_protocol import RndfError

        if isinstance(exc, (RndfError, ValueError, FileNotFoundError)):
            print(f"rndf {args.command}: {exc}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())
