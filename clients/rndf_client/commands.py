"""The client package's commands: `rndf up` and `rndf status`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rndf_protocol import RndfError, keys
from rndf_protocol.messages import HealthReply, HealthRequest
from rndf_protocol.transport import SessionConfig, call, live_services, open_session


def _up(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from rndf_client.launcher import Launcher
    from rndf_protocol.logs import setup_logging

    setup_logging("launcher")
    console = Console(stderr=True)
    replicas = {}
    for item in args.replicas:
        service, _, count = item.partition("=")
        if not count.isdigit():
            raise SystemExit(f"rndf up: --replicas takes SERVICE=N, got {item!r}")
        replicas[service] = int(count)
    launcher = Launcher(port=args.port, only=args.only, log_dir=Path(args.log_dir), extra_env=_viz_env(args, console), replicas=replicas)
    with console.status("starting the router and services..."):
        launcher.start(timeout=args.timeout)
    table = Table(title=f"rndf up: router {launcher.endpoint}")
    for col in ("service", "pid", "log"):
        table.add_column(col)
    for row in launcher.table():
        table.add_row(row["service"], str(row["pid"]), row["log"] or "")
    console.print(table)
    console.print("all services live; Ctrl-C stops everything")
    print(json.dumps({"event": "ready", "endpoint": launcher.endpoint}), flush=True)
    launcher.run()
    return 0


def _viz_env(args: argparse.Namespace, console) -> dict[str, str]:
    """Environment that puts every service into one shared Rerun recording (rndf_protocol.viz)."""
    import uuid

    if not (args.viz or args.viz_dir):
        return {}
    env = {"RNDF_RECORDING_ID": f"rndf-up-{uuid.uuid4().hex[:8]}"}
    if args.viz_dir:
        env["RNDF_RERUN"] = f"save:{args.viz_dir}"
        console.print(
            f"rerun: every service records into {args.viz_dir}/<service>.rrd; open them together with `rerun {args.viz_dir}/*.rrd`"
        )
        return env
    import rerun as rr

    from rndf_protocol.viz import APP_ID, blueprint

    recording = rr.RecordingStream(APP_ID, recording_id=env["RNDF_RECORDING_ID"])
    url = rr.serve_grpc(recording=recording, default_blueprint=blueprint())  # lives as long as `rndf up`
    env["RNDF_RERUN"] = f"grpc:{url}"
    console.print(f"rerun: services stream to {url}; watch with `rerun --connect {url}`")
    return env


def service_status(session, timeout: float = 2.0) -> list[dict]:
    rows = []
    for service, instance in live_services(session):
        row = {"service": service, "instance": instance}
        try:
            reply = call(session, keys.health(service), HealthRequest(), HealthReply, timeout=timeout)
            row.update(version=reply.version, uptime_s=round(reply.uptime_s, 1), ok=reply.ok, details=reply.details)
        except RndfError as exc:
            row.update(ok=False, error=str(exc))
        rows.append(row)
    return rows


def _status(args: argparse.Namespace) -> int:
    connect = (args.connect,) if args.connect else SessionConfig.from_env().connect
    session = open_session(SessionConfig.from_env(connect=connect))
    try:
        rows = service_status(session)
    finally:
        session.close()
    if args.json:
        print(json.dumps(rows))
    else:
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"rndf status ({', '.join(connect)})")
        for col in ("service", "instance", "version", "uptime_s", "ok"):
            table.add_column(col)
        for r in rows:
            table.add_row(r["service"], r["instance"], str(r.get("version", "-")), str(r.get("uptime_s", "-")), str(r.get("ok")))
        Console().print(table)
        if not rows:
            print("no live services (is `rndf up` running?)", file=sys.stderr)
    return 0 if rows else 1


def register(sub: argparse._SubParsersAction) -> None:
    up = sub.add_parser("up", help="start a local Zenoh router and every service, and watch them")
    up.add_argument("--port", type=int, default=None, help="router port (default from deploy/services.toml)")
    up.add_argument("--only", nargs="+", default=None, help="start only these services")
    up.add_argument("--log-dir", default="logs/services")
    up.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for every service to be live")
    up.add_argument("--replicas", nargs="+", default=[], help="several processes of a service, e.g. descriptor=2")
    up.add_argument("--viz", action="store_true", help="serve one shared Rerun recording of every service (prints the viewer URL)")
    up.add_argument("--viz-dir", default=None, help="instead, every service saves the shared recording to DIR/<service>.rrd")
    up.set_defaults(func=_up)
    st = sub.add_parser("status", help="list live services with their versions")
    st.add_argument("--connect", default=None, help="router endpoint, e.g. tcp/127.0.0.1:7447")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=_status)
