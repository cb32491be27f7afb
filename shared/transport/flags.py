"""The connection flags every edgefleet program takes, and the `ConnectionConfig` they give.

Defined once here, so that `edgefleet robot`, `edge`, `central`, `router` and the benchmarks that pass
them on spell, default and explain them alike.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from shared.transport.zenoh_config import (
    DEFAULT_ROUTER_ENDPOINT,
    MODES,
    ConnectionConfig,
    Mode,
    security_json5,
)


def add_connection_flags(parser: argparse.ArgumentParser, *, default_mode: Mode = "client") -> None:
    """Add `--connect`, `--listen`, `--config`, `--mode` (the flags every edgefleet program takes)."""
    g = parser.add_argument_group("Zenoh connection")
    g.add_argument("--mode", choices=MODES, default=default_mode, help=f"Zenoh mode (default {default_mode})")
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"endpoint to connect to, e.g. {DEFAULT_ROUTER_ENDPOINT} (repeatable)",
    )
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="endpoint to listen on")
    g.add_argument("--config", type=Path, default=None, metavar="FILE", help="Zenoh JSON5 config file")
    g.add_argument(
        "--identity",
        default=None,
        metavar="NAME",
        help="who this program is to a secured router: its certificate (--tls-dir) or user name",
    )
    g.add_argument(
        "--tls-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="mutual TLS with DIR/ca.pem and DIR/<identity>.pem/.key (from `edgefleet certs`)",
    )
    g.add_argument(
        "--password-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="user/password auth: this identity's password (router mode: the user:password dictionary)",
    )
    add_net_priority_flag(
        g,
        default=0,
        help="run this process's Zenoh network threads under SCHED_FIFO at this priority, so a message "
        "is sent or taken in at once on a busy host (needs CAP_SYS_NICE; default 0: normal priority)",
    )


def add_net_priority_flag(g: argparse._ActionsContainer, *, default: int, help: str) -> None:
    """`--net-priority 0-99`: every program's (`add_connection_flags`) and the benchmarks' that pass it on."""
    g.add_argument(
        "--net-priority", type=int, default=default, choices=range(0, 100), metavar="0-99", help=help
    )


def connection_from_args(args: argparse.Namespace, *, lease_s: float | None = None) -> ConnectionConfig:
    """The ConnectionConfig of parsed `add_connection_flags` arguments."""
    connect = tuple(args.connect)
    if not connect and args.config is None and args.mode == "client":
        connect = (DEFAULT_ROUTER_ENDPOINT,)
    return ConnectionConfig(
        mode=args.mode,
        connect=connect,
        listen=tuple(args.listen),
        config_file=args.config,
        lease_s=lease_s,
        extra_json5=security_json5(
            mode=args.mode,
            identity=getattr(args, "identity", None),
            tls_dir=getattr(args, "tls_dir", None),
            password_file=getattr(args, "password_file", None),
        ),
        net_priority=getattr(args, "net_priority", 0),
    )


__all__ = ["add_connection_flags", "add_net_priority_flag", "connection_from_args"]
