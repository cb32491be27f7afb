"""`edgefleet bench`: the benchmarks, one nested subcommand each.

The argument definitions live here and cost nothing to import; a benchmark's module (numpy, scikit-fuzzy,
torch, ...) is imported only when that benchmark runs, and exposes `run(args) -> int`.
"""

from __future__ import annotations

import argparse
import importlib
import os
from collections.abc import Callable
from pathlib import Path

from shared.flags import (
    LARGE_WAREHOUSE,
    add_loop_priority_flag,
    add_planner_nice_flag,
    add_robot_nice_flag,
    add_scenario_flag,
)
from shared.transport.flags import add_net_priority_flag

NET_PRIORITY = 10  # bench fleet's --net-priority: Zenoh network threads under SCHED_FIFO 10
LOOP_PRIORITY = 5  # bench fleet's --loop-priority: the robots' control loops under SCHED_FIFO 5


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _control_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the results to FILE as JSON")
    p.add_argument(
        "--n-agreement",
        type=_positive_int,
        default=10_000,
        metavar="N",
        help="random inputs compared with scikit-fuzzy (default 10000)",
    )
    p.add_argument(
        "--repeats",
        type=_positive_int,
        default=7,
        metavar="R",
        help="timing blocks per fast form; the median block is reported (default 7)",
    )
    p.add_argument(
        "--skfuzzy-calls",
        type=_positive_int,
        default=200,
        metavar="N",
        help="scikit-fuzzy compute() calls timed; the median is reported (default 200)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the random inputs (default 0)")


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def default_maps_dir() -> Path:
    """The reference maps (docs/design.md, "Reference maps"): $EDGEFLEET_MAPS, else `shared/maps` beside the
    checkout."""
    env = os.environ.get("EDGEFLEET_MAPS")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "maps"


def _plan_arguments(p: argparse.ArgumentParser) -> None:
    root = Path(__file__).resolve().parents[1]
    p.add_argument(
        "--maps-dir", type=Path, default=default_maps_dir(), help="reference maps folder ($EDGEFLEET_MAPS)"
    )
    p.add_argument("--out", type=Path, default=root / "docs" / "benchmarks", help="where to write the report")
    p.add_argument("--planners", default="sa,astar,thetastar,apf,rrtstar", help="planners to compare")
    p.add_argument(
        "--slow-planners", default="thetastar,apf,rrtstar", help="planners run on a sample of each map"
    )
    p.add_argument("--slow-sample", type=_positive_int, default=40, help="problems per map for slow planners")
    p.add_argument("--limit", type=_positive_int, default=None, help="problems per map (default: all)")
    p.add_argument("--batch", type=_positive_int, default=32, help="sa batch size for the optimality runs")
    p.add_argument("--iterations", type=_int_list, default=[100, 200, 300, 400, 500], help="Table 1 budgets")
    p.add_argument("--table1-problems", type=_positive_int, default=10)
    p.add_argument("--batch-sizes", type=_int_list, default=[1, 8, 32, 64])
    p.add_argument("--rrt-time-s", type=float, default=1.0, help="rrtstar time budget per problem")


def _fleet_arguments(p: argparse.ArgumentParser) -> None:
    root = Path(__file__).resolve().parents[1]
    p.add_argument(
        "--robots", type=_int_list, default=[10, 25, 50, 100], help="fleet sizes (default 10,25,50,100)"
    )
    p.add_argument(
        "--duration", type=float, default=60.0, help="measured seconds per fleet size (default 60)"
    )
    p.add_argument("--pose-rate-hz", type=float, default=10.0, help="every robot's pose rate (default 10)")
    p.add_argument(
        "--rate-hz", type=float, default=None, help="robots' control rate (default: the pose rate)"
    )
    p.add_argument(
        "--processes",
        type=_positive_int,
        default=None,
        metavar="K",
        help="robot processes, each with N/K of the robots (default: one per CPU, at most N)",
    )
    _others_from_flag(p)
    p.add_argument(
        "--sensor-beams",
        type=_positive_int,
        default=180,
        help="each robot's range-sensor beams (default 180)",
    )
    add_robot_nice_flag(p)
    add_planner_nice_flag(p, help="the edge's planner process nice (default 10, the edge's own default)")
    _priority_flags(p)
    add_scenario_flag(p, default=LARGE_WAREHOUSE)
    p.add_argument("--out", type=Path, default=root / "docs" / "benchmarks", help="where to write the report")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _batching_arguments(p: argparse.ArgumentParser) -> None:
    root = Path(__file__).resolve().parents[1]
    p.add_argument(
        "--maps-dir", type=Path, default=default_maps_dir(), help="reference maps folder ($EDGEFLEET_MAPS)"
    )
    p.add_argument("--out", type=Path, default=root / "docs" / "benchmarks", help="where to write the report")
    p.add_argument("--problems", type=_positive_int, default=64, help="problems (default 64, as bench plan)")
    p.add_argument("--batch-sizes", type=_int_list, default=[8, 32, 64], help="besides 1 (default 8,32,64)")
    p.add_argument("--repeats", type=_positive_int, default=3, help="interleaved rounds (default 3)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def _busy_fraction(text: str) -> float:
    value = float(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"must be between 0 and 1 (exclusive), got {text}")
    return value


def _callback_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--subscribers", type=_positive_int, default=20, help="callback subscribers (default 20)")
    p.add_argument(
        "--busy", type=_busy_fraction, default=0.6, help="share of the time the main thread computes (0.6)"
    )
    p.add_argument("--duration", type=float, default=10.0, help="seconds of puts per configuration (10)")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the results to FILE as JSON")


def _tick_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_flag(p, default=LARGE_WAREHOUSE, help="scenario TOML (warehouse-large)")
    p.add_argument("--robots", type=_positive_int, default=100, help="robots per fleet (default 100)")
    p.add_argument("--warmup", type=_positive_int, default=100, help="rounds with the edges planning (100)")
    p.add_argument("--rounds", type=_positive_int, default=150, help="timed rounds per fleet (default 150)")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the results to FILE as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _history_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--trials", type=_positive_int, default=30, help="new subscribers, one after the other (30)"
    )
    p.add_argument("--rate-hz", type=_positive_float, default=50.0, help="the publisher's put rate (50)")
    p.add_argument("--collect-s", type=_positive_float, default=1.0, help="each trial collects this long (1)")
    p.add_argument(
        "--repair-s", type=_positive_float, default=1.0, help="then waits this long on a repair (1)"
    )
    p.add_argument("--gap-s", type=float, default=0.2, help="pause between trials (0.2)")
    p.add_argument(
        "--no-history",
        action="store_true",
        help="subscribe without history: every trial misses the samples put before it, for the repair",
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the results to FILE as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _path_list(text: str) -> list[Path]:
    paths = [Path(v.strip()) for v in text.split(",") if v.strip()]
    if not paths:
        raise argparse.ArgumentTypeError(f"expected comma-separated paths, got {text!r}")
    return paths


def _name_list(text: str) -> list[str]:
    names = [v.strip() for v in text.split(",") if v.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {text!r}")
    return names


def _on_off_list(text: str) -> list[bool]:
    words = _name_list(text)
    bad = [w for w in words if w not in ("on", "off")]
    if bad:
        raise argparse.ArgumentTypeError(f"expected on, off or on,off, got {text!r}")
    return list(dict.fromkeys(w == "on" for w in words))


def _others_from_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--others-from",
        choices=["edge", "poses"],
        default="edge",
        help="where each robot takes the other robots' positions from: the edge's fleet view, one message "
        "per period (default), or every robot's pose key (N² pose deliveries)",
    )


def _priority_flags(p: argparse.ArgumentParser) -> None:
    """--net-priority and --loop-priority: how a fleet benchmark shares the host's cores."""
    add_net_priority_flag(
        p,
        default=NET_PRIORITY,
        help=f"`--net-priority` of the router, the edge and the robot processes: their Zenoh network "
        f"threads under SCHED_FIFO at this priority (default {NET_PRIORITY}; 0: normal priority; needs "
        "CAP_SYS_NICE, else each process warns and keeps normal priority). This benchmark's own "
        "subscriber keeps normal priority",
    )
    add_loop_priority_flag(
        p,
        default=LOOP_PRIORITY,
        help=f"`--loop-priority` of the robot processes: their control loops under SCHED_FIFO at this "
        f"priority, below --net-priority, process k of K starting its rounds k/K of a period into each "
        f"(default {LOOP_PRIORITY}; 0: normal priority; bench throughput runs the edge's loop one below)",
    )


def _throughput_arguments(p: argparse.ArgumentParser) -> None:
    narrow = LARGE_WAREHOUSE.with_name("warehouse-narrow.toml")
    p.add_argument("--robots", type=_int_list, default=[10, 25, 50], help="fleet sizes (default 10,25,50)")
    p.add_argument(
        "--duration-min", type=_positive_float, default=10.0, help="measured minutes per run (default 10)"
    )
    p.add_argument(
        "--planners",
        type=_name_list,
        default=["tiered", "sa", "visibility"],
        help="the edge's planner in each run, compared in the same sweep (default tiered,sa,visibility)",
    )
    p.add_argument(
        "--scenarios",
        type=_path_list,
        default=[LARGE_WAREHOUSE, narrow],
        help="scenario TOMLs (default scenarios/warehouse-large.toml,scenarios/warehouse-narrow.toml)",
    )
    p.add_argument(
        "--processes",
        type=_positive_int,
        default=None,
        metavar="K",
        help="robot processes per run, each with N/K of the robots (default: one per CPU, at most N)",
    )
    p.add_argument(
        "--safety-m", type=float, default=0.3, help="the safety distance between discs (default 0.3)"
    )
    p.add_argument(
        "--cruise-speed", type=_positive_float, default=0.5, help="free-flow speed, m/s (the robots' 0.5)"
    )
    p.add_argument(
        "--turn-rate", type=_positive_float, default=1.0, help="free-flow turn rate, rad/s (default 1.0)"
    )
    p.add_argument(
        "--pallets",
        type=int,
        default=6,
        help="hidden pallets on the floor for the robots to discover, so sightings are timed (default 6)",
    )
    p.add_argument(
        "--resolution",
        type=_on_off_list,
        default=[True],
        help="the edge resolves deadlocks: on, off, or on,off to compare (default on)",
    )
    p.add_argument("--seed", type=int, default=0, help="the edge's task seed (default 0)")
    _others_from_flag(p)
    _priority_flags(p)
    p.add_argument("--json", type=Path, metavar="FILE", help="write the runs to FILE as JSON")
    p.add_argument("--out", type=Path, default=None, help="write throughput.md and its plots to this folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _bends_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=int, default=40, help="seeds per case (default 40)")
    p.add_argument("--jitter-ms", type=float, default=10.0, help="mean extra tick length, ms (default 10)")
    p.add_argument(
        "--rejoin",
        type=_fractions,
        default=[0.9, 0.25],
        help="hand-back fractions of the centre threshold for departures (default 0.9,0.25)",
    )
    p.add_argument("--json", type=Path, default=None, help="write the rows as JSON here")


def _versions_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", type=Path, default=Path("scenarios/warehouse-large.toml"))
    p.add_argument("--versions", type=int, default=20, help="map versions (default 20)")
    p.add_argument("--obstacles", type=int, default=6, help="discovered boxes per version (default 6)")
    p.add_argument("--problems", type=int, default=8, help="problems per version (default 8)")
    p.add_argument(
        "--radius", type=float, default=0.4, help="robot radius, m (default 0.4: tiered's 0.25 + 0.15)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="write the result as JSON here")


def _fractions(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


# name -> (module with run(args), one-line help, argument definitions). One line per benchmark.
BENCHMARKS: dict[str, tuple[str, str, Callable[[argparse.ArgumentParser], None]]] = {
    "bends": (
        "benchmarks.bends",
        "the path tracker alone through route bends and departures: smoothed heading, hand-back thresholds",
        _bends_arguments,
    ),
    "versions": (
        "benchmarks.versions",
        "planning on a fused map version: tables derived from the base map's against built from scratch",
        _versions_arguments,
    ),
    "batching": (
        "benchmarks.batching",
        "sa in batches against one by one, interleaved rounds, best of each",
        _batching_arguments,
    ),
    "control": (
        "benchmarks.control",
        "fuzzy controller: decision time against scikit-fuzzy, and their agreement",
        _control_arguments,
    ),
    "plan": (
        "benchmarks.plan",
        "planners: optimality on MovingAI maps, the method's Table 1, batching",
        _plan_arguments,
    ),
    "callbacks": (
        "benchmarks.callbacks",
        "Zenoh put to Python callback latency while the receiver's main thread computes",
        _callback_arguments,
    ),
    "tick": (
        "benchmarks.tick",
        "a robot's control tick: the compiled kernels against their numpy twins, fleets compared tick by tick",
        _tick_arguments,
    ),
    "history": (
        "benchmarks.history",
        "zenoh-ext history to a new subscriber: samples it misses, and fetch_history's repair of them",
        _history_arguments,
    ),
    "throughput": (
        "benchmarks.throughput",
        "lifelong pick-and-drop: tasks per robot-hour, gaps, near misses, deadlocks, planners A/B",
        _throughput_arguments,
    ),
    "fleet": (
        "benchmarks.fleet",
        "fleet load: N robots at the pose rate: pose loss and age, planning, edge CPU and memory",
        _fleet_arguments,
    ),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one nested subcommand per benchmark to the `bench` parser."""
    sub = parser.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    for name, (module_name, help_text, add) in BENCHMARKS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_benchmark_module=module_name)
        add(p)


def run(args: argparse.Namespace) -> int:
    """Run the chosen benchmark; its exit status."""
    return int(importlib.import_module(args._benchmark_module).run(args))
