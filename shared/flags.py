"""The command-line flags several edgefleet commands take, each defined once: `--fleet`, `--scenario`,
`--loop-priority`, `--robot-nice` and `--planner-nice` (the connection flags are in
`shared.transport.flags`), and the loading of a `--scenario` file.

A command keeps its own default and help text where it had one (a measurement's fleet is `measure`, a
benchmark's map the large warehouse); what is shared is the flag's spelling, type and meaning, and how a
bad scenario file is reported. Importing this module costs nothing: the map loaders come in only when a
scenario is loaded, so `edgefleet --help` stays fast.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING, TypeAlias

if TYPE_CHECKING:
    from shared.maps.scenario import Scenario

log = logging.getLogger(__name__)

SCENARIOS_DIR = Path(__file__).resolve().parents[1] / "scenarios"
SMALL_WAREHOUSE = SCENARIOS_DIR / "warehouse-small.toml"
LARGE_WAREHOUSE = SCENARIOS_DIR / "warehouse-large.toml"
ROBOT_NICE = 5  # the simulated robots' processes yield the shared cores to the router, edge and links
PLANNER_NICE = 10  # the edge's planner process yields the cores to the edge's loop and the robots

Flags: TypeAlias = argparse._ActionsContainer  # a parser or one of its argument groups


def add_fleet_flag(p: Flags, *, default: str = "demo", help: str | None = None) -> None:
    """`--fleet NAME`: the fleet, the key namespace (shared.keys) of every program that serves it."""
    p.add_argument("--fleet", default=default, help=help)


def add_scenario_flag(
    p: Flags, *, default: Path = SMALL_WAREHOUSE, help: str | None = None, flag: str = "--scenario"
) -> None:
    """`--scenario FILE` (or `flag`): a scenario TOML, the map, robots and stations (shared.maps.scenario);
    read it with `load_scenario_arg`."""
    p.add_argument(flag, type=Path, default=default, help=help)


def load_scenario_arg(path: Path, *, log: logging.Logger = log) -> Scenario | None:
    """The scenario file a command was given, or None once it has logged on `log` (the command's own)
    what is wrong and where: the file, and the line where one applies. The command then exits 2, as on
    any bad argument."""
    from shared.maps import MapFormatError
    from shared.maps.scenario import load_scenario

    try:
        return load_scenario(path)
    except (OSError, MapFormatError) as err:
        log.error("cannot load scenario: %s", err)
        return None


def add_loop_priority_flag(p: Flags, *, default: int, help: str) -> None:
    """`--loop-priority 0-99`: `edgefleet robot`'s control loop, and the benchmarks' that pass it on."""
    p.add_argument(
        "--loop-priority", type=int, default=default, choices=range(0, 100), metavar="0-99", help=help
    )


def loop_priority_problem(loop_priority: int, net_priority: int) -> str | None:
    """What is wrong with running a control loop at `loop_priority` beside network threads at
    `net_priority` (0: not raised), or None."""
    if loop_priority and net_priority and loop_priority >= net_priority:
        return (
            f"--loop-priority ({loop_priority}) must be below --net-priority ({net_priority}): "
            "a loop at or above them holds up the network threads that carry its own messages"
        )
    return None


def add_robot_nice_flag(p: Flags) -> None:
    """`--robot-nice 0-19` (default ROBOT_NICE): the tools that run simulated robots beside the edge."""
    p.add_argument(
        "--robot-nice",
        type=int,
        default=ROBOT_NICE,
        choices=range(0, 20),
        metavar="0-19",
        help=f"how much the simulated robots' processes lower their CPU priority (default {ROBOT_NICE}): "
        "on a floor each robot has its own computer, here they share the cores with the router and the "
        "edge they load, and yield them to those first",
    )


def add_planner_nice_flag(p: Flags, *, help: str) -> None:
    """`--planner-nice 0-19` (default PLANNER_NICE): the edge's, and the benchmarks' that start an edge."""
    p.add_argument(
        "--planner-nice", type=int, default=PLANNER_NICE, choices=range(0, 20), metavar="0-19", help=help
    )


__all__ = [
    "LARGE_WAREHOUSE",
    "PLANNER_NICE",
    "ROBOT_NICE",
    "SMALL_WAREHOUSE",
    "add_fleet_flag",
    "add_loop_priority_flag",
    "add_planner_nice_flag",
    "add_robot_nice_flag",
    "add_scenario_flag",
    "load_scenario_arg",
    "loop_priority_problem",
]
