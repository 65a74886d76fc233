"""A Zenoh router in Python (`mode: router`, loopback, multicast scouting off): the local stand-in
for the `eclipse/zenoh` router container, and the router image (deploy/docker/router.Dockerfile). `python -m rndf_protocol.router --listen tcp/127.0.0.1:7447`"""

from __future__ import annotations

import argparse

from rndf_protocol.logs import setup_logging
from rndf_protocol.stopping import StopSignal
from rndf_protocol.transport import SessionConfig, open_session


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--listen", action="append", default=None, help="endpoint(s), default tcp/127.0.0.1:7447")
    parser.add_argument("-c", "--config", default=None, help="a zenoh JSON5 config file (overrides --listen); -c as zenohd takes it")
    args = parser.parse_args(argv)
    log = setup_logging("router")
    listen = tuple(args.listen or ["tcp/127.0.0.1:7447"])
    session = open_session(SessionConfig(mode="router", connect=(), listen=listen, config_file=args.config))
    stop = StopSignal()
    log.info("router listening", extra={"listen": list(listen)})
    stop.wait()
    session.close()


if __name__ == "__main__":
    main()
