"""The `edgefleet` command: one entry point whose subcommands live in their own modules.

Each subcommand module exposes `add_arguments(parser)` and `run(args) -> int`. Modules are imported
only when their subcommand runs, so `edgefleet --help` does not pay for torch or zenoh imports.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from edgefleet import __version__

# name -> (module, one-line help). `bench` has its own nested subcommands.
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("robot_agent.sim_cli", "simulate one robot tracking a path offline and report tracking metrics"),
    "plan": ("edge_server.plan_cli", "plan paths on a map with a chosen planner and print JSON"),
    "bench": ("benchmarks.cli", "run a benchmark (control, plan, ...)"),
    "robot": ("robot_agent.agent_cli", "run robot agents (one Zenoh session each) in their simulated world"),
    "edge": ("edge_server.edge_cli", "run the edge server: map fusion, batched planning, routes, metrics"),
    "demo": ("edgefleet.demo", "run the local multi-robot demo: router, edge and robots as processes"),
    "router": ("edgefleet.router", "run a Zenoh router (the embedded default config or --config FILE)"),
    "link": ("edgefleet.link_cli", "run a link emulator (delay, jitter, bandwidth, cuts) before a router"),
    "central": ("edgefleet.central", "run the central controller: the robots' tracking decided at the edge"),
    "measure": ("edgefleet.measure", "measure traffic, latency, tracking: edge vs central over link delays"),
    "chaos": (
        "edgefleet.chaos",
        "inject one fault (edge/robot/router kill, freeze, link cut) and report recovery",
    ),
    "certs": ("edgefleet.certs", "create a CA, certificates, passwords and router access rules for a fleet"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="edgefleet", description=__doc__)
    parser.add_argument("--version", action="version", version=f"edgefleet {__version__}")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module_name)
        # Argument definitions are cheap to import; heavy imports live in the modules' run().
        importlib.import_module(module_name).add_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
