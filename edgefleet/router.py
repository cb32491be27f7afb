"""`edgefleet router`: a Zenoh router (a Python session in router mode) that robots and the edge join.

It starts from `--config FILE` or the embedded default `deploy/router.json5`; `--listen`/`--connect`
override the file. It runs until SIGINT or SIGTERM, then closes its session and exits 0.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import threading
from pathlib import Path

from shared.host import freeze_startup_heap, stop_on_signals
from shared.transport import DEFAULT_ROUTER_ENDPOINT, ConnectionConfig, init_logging, open_transport
from shared.transport.flags import add_connection_flags, connection_from_args

log = logging.getLogger(__name__)

DEFAULT_CONFIG_FILE = Path(__file__).resolve().parents[1] / "deploy" / "router.json5"
"""The embedded default: loopback listener, multicast scouting off, timestamping on."""

# What the embedded default file says, for an installed copy that does not ship deploy/.
_FALLBACK_EXTRA_JSON5 = (("timestamping/enabled", "true"),)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_connection_flags(parser, default_mode="router")
    parser.add_argument(
        "--ready-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the listen endpoints (one a line) to FILE once the router is listening",
    )


def router_connection(args: argparse.Namespace) -> ConnectionConfig:
    """The router's ConnectionConfig: the flags over `--config`, else over the embedded default."""
    conn = connection_from_args(args)
    if conn.config_file is not None:
        return conn
    if DEFAULT_CONFIG_FILE.is_file():
        return dataclasses.replace(conn, config_file=DEFAULT_CONFIG_FILE)
    listen = conn.listen or (DEFAULT_ROUTER_ENDPOINT,)
    return dataclasses.replace(conn, listen=listen, extra_json5=_FALLBACK_EXTRA_JSON5)


def listen_endpoints(conn: ConnectionConfig) -> list[str]:
    """The endpoints the router will listen on, as its Zenoh config says (raises ValueError if broken)."""
    value = json.loads(conn.to_zenoh().get_json("listen/endpoints"))
    if isinstance(value, dict):  # Zenoh's per-mode form: {"router": [...], "peer": [...]}
        value = value.get(conn.mode, [])
    return [str(e) for e in value]


def _write_atomically(path: Path, text: str) -> None:
    # Readers poll for the file: they must never see it half written.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def serve_router(conn: ConnectionConfig, *, stop: threading.Event, ready_file: Path | None = None) -> int:
    """Run a router until `stop` is set; 0 on a clean stop, 1 if the config is wrong or it cannot open."""
    if conn.mode != "router":
        log.error("edgefleet router runs in router mode, not %r", conn.mode)
        return 2
    endpoints: list[str] = []
    try:
        endpoints = listen_endpoints(conn)
        transport = open_transport(conn)
    except ValueError as err:
        log.error("%s", err)
        return 1
    except Exception as err:  # zenoh's own error: e.g. the port is taken
        log.error("cannot start the router (%s): %s", ", ".join(endpoints) or "no endpoints", err)
        return 1
    try:
        log.info("router listening on %s (config %s)", ", ".join(endpoints), conn.config_file or "built in")
        if conn.connect:
            log.info("router connecting to %s", ", ".join(conn.connect))
        if ready_file is not None:
            _write_atomically(ready_file, "".join(f"{e}\n" for e in endpoints))
        freeze_startup_heap()
        while not stop.wait(0.5):  # a timed wait keeps signal handlers responsive
            pass
    finally:
        transport.close()
        log.info("router closed")
    return 0


def run(args: argparse.Namespace) -> int:
    init_logging()
    stop = threading.Event()
    with stop_on_signals(stop):
        return serve_router(router_connection(args), stop=stop, ready_file=args.ready_file)


__all__ = [
    "DEFAULT_CONFIG_FILE",
    "add_arguments",
    "listen_endpoints",
    "router_connection",
    "run",
    "serve_router",
]
