"""`rndf`: a thin dispatcher. Each installed rndf package adds its own subcommands through the
`rndf.commands` entry-point group, so a client-only install has only the client's commands."""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rndf", description="relational rearrangement with R-NDF, as services")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for ep in sorted(entry_points(group="rndf.commands"), key=lambda e: e.name):
        ep.load()(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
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
