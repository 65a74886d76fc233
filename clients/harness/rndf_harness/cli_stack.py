"""`rndf soak` (concurrent clients and malformed payloads against a stack) and `rndf results`
(docs/RESULTS.md from the saved records, optionally re-running them first)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from rndf_protocol.transport import SessionConfig


def _soak(args: argparse.Namespace) -> int:
    from rndf_harness.soak import soak
    from rndf_protocol.demos import load_demos

    _, _, demos = load_demos(args.demos)
    clouds = {"A": demos[0].cloud_A, "B": demos[0].cloud_B}
    connect = args.connect or SessionConfig.from_env().connect[0]
    figures = soak(connect, args.task, clouds, args.clients, args.solves, args.malformed, args.deadline)
    print(json.dumps(figures))
    if args.save:
        from rndf_harness.results import save_record

        save_record(
            args.save, "Soak: concurrent clients and malformed payloads", figures, "Against a local stack (`rndf up`), loopback only."
        )
    bad = figures["solves"]["mixed_up"] or figures["malformed"]["not_invalid_argument"] or not all(figures["healthy_after"].values())
    return 1 if bad else 0


def _results(args: argparse.Namespace) -> int:
    from rndf_harness.results import rerun, rerun_commands, rerun_log, write_results

    failed = []
    if args.rerun:
        if args.lanes < 1:
            raise SystemExit(f"--lanes: at least 1, got {args.lanes}")
        try:
            jobs = rerun_commands(Path(args.dir), args.rerun)
        except ValueError as e:
            raise SystemExit(str(e)) from None
        if args.dry_run:
            print("\n".join(shlex.join(argv) for _, argv in jobs))
            return 0
        outcomes = rerun(jobs, args.lanes, Path(args.log_dir))
        failed = [
            f"{path} (exit {o.exit_code}, log {rerun_log(Path(args.log_dir), path)})" for path, o in outcomes.items() if not o.rewritten
        ]
        print(f"{len(jobs) - len(failed)} of {len(jobs)} records saved again", file=sys.stderr)
        if failed:
            print("\n".join(["not saved, kept as they were:", *failed]), file=sys.stderr)
    print(write_results(Path(args.dir), Path(args.out)))
    return 1 if failed else 0


def _compose_check(args: argparse.Namespace) -> int:
    from rndf_harness.compose_check import CheckFailed, check
    from rndf_harness.results import save_record

    start = time.monotonic()
    try:
        summary = check(secure=args.secure, solves=args.solves)
    except CheckFailed as exc:
        print(f"compose-check FAILED: {exc}", file=sys.stderr)
        return 1
    summary["total_s"] = round(time.monotonic() - start, 1)
    print(json.dumps(summary))
    if args.save:
        title = "docker compose, built and run here" + (" (secure variant)" if args.secure else "")
        save_record(
            args.save,
            title,
            summary,
            "Images FROM a Debian base made with debootstrap (no registry); 2-core CPU; solve latency through the containers beside `rndf up`, same machine, same run.",
        )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    so = sub.add_parser("soak", help="concurrent clients and malformed payloads against a running stack")
    so.add_argument("--connect", default=None)
    so.add_argument("--task", default="bowl_on_mug")
    so.add_argument("--demos", default="services/solver/rndf_solver/demos/bowl_on_mug", help="clouds to solve on (a demo directory)")
    so.add_argument("--clients", type=int, default=8)
    so.add_argument("--solves", type=int, default=50)
    so.add_argument("--malformed", type=int, default=1000)
    so.add_argument("--deadline", type=float, default=3600.0, help="stop the load after this many seconds")
    so.add_argument("--json", action="store_true", help="(the output is always JSON)")
    so.add_argument("--save", default=None)
    so.set_defaults(func=_soak)
    res = sub.add_parser("results", help="regenerate docs/RESULTS.md from the saved benchmark records")
    res.add_argument("--dir", default="docs/results")
    res.add_argument("--out", default="docs/RESULTS.md")
    res.add_argument(
        "--rerun", nargs="+", default=[], metavar="GLOB", help="first run these records' own commands again, e.g. 'success_mug_on_rack_*'"
    )
    res.add_argument("--lanes", type=int, default=1, help="with --rerun: commands at a time")
    res.add_argument("--log-dir", default="runs/rerun", help="with --rerun: each command's output, NAME.log")
    res.add_argument("--dry-run", action="store_true", help="with --rerun: print the commands only")
    res.set_defaults(func=_results)
    cc = sub.add_parser("compose-check", help="build every image, run docker compose up and check the stack from the host, then down")
    cc.add_argument(
        "--secure", action="store_true", help="with docker-compose.secure.yml: authenticated services, an anonymous client refused"
    )
    cc.add_argument("--solves", type=int, default=10, help="timed solves through the containers and through `rndf up`")
    cc.add_argument("--save", default=None, help="save the summary for `rndf results`, e.g. docs/results/compose.json")
    cc.set_defaults(func=_compose_check)
