"""`edgefleet link`: a link emulator (delay, jitter, bandwidth, cuts) between robots and the Zenoh router.

It runs until SIGINT or SIGTERM, then prints its byte counters as JSON on stdout and exits 0. With
`--stats-file` it also writes them there every second (atomically) and on exit.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import threading
from pathlib import Path
from typing import Any

from shared.host import stop_on_signals
from shared.linkemu import Address, LinkEmulator, LinkProfile

log = logging.getLogger(__name__)

STATS_PERIOD_S = 1.0


def host_port(text: str) -> Address:
    """`HOST:PORT` (or `tcp/HOST:PORT`, as Zenoh writes endpoints) as an address."""
    host, sep, port = text.removeprefix("tcp/").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def cut_spec(text: str) -> tuple[float, float]:
    """`START_S:DURATION_S` as a (start_s, duration_s) cut."""
    try:
        start, duration = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START_S:DURATION_S, got {text!r}") from None
    return start, duration


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        type=host_port,
        default=("127.0.0.1", 7448),
        metavar="HOST:PORT",
        help="default 127.0.0.1:7448",
    )
    parser.add_argument(
        "--upstream",
        type=host_port,
        default=("127.0.0.1", 7447),
        metavar="HOST:PORT",
        help="the router's port",
    )
    parser.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay, each direction")
    parser.add_argument("--jitter-ms", type=float, default=0.0, help="per-chunk jitter (never reorders)")
    parser.add_argument("--jitter-distribution", choices=["uniform", "normal"], default="uniform")
    parser.add_argument(
        "--bandwidth-kbps", type=float, default=None, help="per direction (default unlimited)"
    )
    parser.add_argument(
        "--cut",
        type=cut_spec,
        action="append",
        default=[],
        metavar="START_S:DURATION_S",
        help="take the link down at START_S after start for DURATION_S (repeatable)",
    )
    parser.add_argument("--random-cut-mean-interval-s", type=float, default=None, metavar="S")
    parser.add_argument("--random-cut-duration-s", type=float, default=1.0, metavar="S")
    parser.add_argument("--seed", type=int, default=0, help="seed of jitter and random cuts")
    parser.add_argument(
        "--stats-file", type=Path, default=None, metavar="FILE", help="stats JSON, every --stats-period-s"
    )
    parser.add_argument(
        "--stats-period-s",
        type=float,
        default=STATS_PERIOD_S,
        metavar="S",
        help=f"how often the stats file is rewritten (default {STATS_PERIOD_S:g})",
    )


def profile_from_args(args: argparse.Namespace) -> LinkProfile:
    """The LinkProfile the flags describe (raises ValueError if inconsistent)."""
    return LinkProfile(
        delay_ms=args.delay_ms,
        jitter_ms=args.jitter_ms,
        jitter_distribution=args.jitter_distribution,
        bandwidth_kbps=args.bandwidth_kbps,
        cuts=tuple(args.cut),
        random_cut_mean_interval_s=args.random_cut_mean_interval_s,
        random_cut_duration_s=args.random_cut_duration_s,
        seed=args.seed,
    )


def _write_stats(path: Path, stats: dict[str, Any]) -> None:
    # Readers poll the file: they must never see it half written.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(stats, indent=1))
    tmp.replace(path)


def serve_link(
    emu: LinkEmulator,
    *,
    stop: threading.Event,
    stats_file: Path | None = None,
    stats_period_s: float = STATS_PERIOD_S,
) -> dict[str, Any] | None:
    """Run `emu` until `stop` is set; its final stats, or None if it could not start."""
    try:
        emu.start()
    except OSError as err:
        log.error("cannot listen on %s:%d: %s", *emu.listen, err)
        return None
    try:
        log.info("link %s:%d -> %s:%d", emu.listen[0], emu.port, *emu.upstream)
        while True:
            if stats_file is not None:
                _write_stats(stats_file, emu.stats())
            if stop.wait(stats_period_s):
                break
    finally:
        emu.stop()
    final = emu.stats()
    if stats_file is not None:
        _write_stats(stats_file, final)
    return final


def run(args: argparse.Namespace) -> int:
    try:
        profile = profile_from_args(args)
    except ValueError as err:
        log.error("%s", err)
        return 2
    if not 0.01 <= args.stats_period_s <= 3600:
        log.error("--stats-period-s must be in [0.01, 3600], got %g", args.stats_period_s)
        return 2
    stop = threading.Event()
    with stop_on_signals(stop):
        final = serve_link(
            LinkEmulator(args.listen, args.upstream, profile),
            stop=stop,
            stats_file=args.stats_file,
            stats_period_s=args.stats_period_s,
        )
    if final is None:
        return 1
    print(json.dumps(final))
    return 0


__all__ = ["add_arguments", "cut_spec", "host_port", "profile_from_args", "run", "serve_link"]
