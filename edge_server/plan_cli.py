"""`edgefleet plan`: plan one problem, or a MovingAI scenario file's problems (batched), and print JSON.

Contract (other tools depend on it): a single problem prints one JSON object; `--scen` prints one JSON
line per problem, in file order, with at least index, start, goal, ok, waypoints, length, plan_time_s.
Coordinates are metres in the map frame; a scenario's cells map to their centres (col + 0.5, row + 0.5)
times the resolution, per the geometry convention of the reference maps.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def _point(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in metres, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"coordinates must be finite, got {text!r}")
    return x, y


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--map", type=Path, required=True, help="a MovingAI .map, a ROS map_server .yaml or a scenario .toml"
    )
    p.add_argument("--start", type=_point, help="X,Y in metres")
    p.add_argument("--goal", type=_point, help="X,Y in metres")
    p.add_argument("--scen", type=Path, help="a MovingAI .scen file: plan its problems")
    p.add_argument("--limit", type=int, default=None, help="plan only the first N problems of --scen")
    p.add_argument(
        "--planner",
        default="sa",
        help="sa | tiered | astar | thetastar | anyangle | apf | rrtstar | visibility",
    )
    p.add_argument("--robot-radius", type=float, default=0.0, help="robot radius in metres (default 0)")
    p.add_argument("--iterations", type=int, default=None, help="iteration budget (planner default if unset)")
    p.add_argument("--time-budget", type=float, default=None, help="time budget per call in seconds")
    p.add_argument("--batch-size", type=int, default=32, help="problems per planner call (default 32)")
    p.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    from edge_server.planning import PlanBudget, PlanningWorld, PlanProblem, make_planner
    from shared.maps import MapFormatError, load_map, load_movingai_scen

    if (args.scen is None) == (args.start is None or args.goal is None):
        log.error("give either --start and --goal, or --scen")
        return 2
    for name, value, minimum in (("--limit", args.limit, 1), ("--batch-size", args.batch_size, 1)):
        if value is not None and value < minimum:
            log.error("%s must be at least %d, got %d", name, minimum, value)
            return 2
    if not (math.isfinite(args.robot_radius) and args.robot_radius >= 0):
        log.error("--robot-radius must be a finite number >= 0, got %s", args.robot_radius)
        return 2
    try:
        grid = load_map(args.map)
        planner = make_planner(args.planner)
        scen = load_movingai_scen(args.scen) if args.scen else None
    except (MapFormatError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    world = PlanningWorld(grid, robot_radius_m=args.robot_radius)
    budget = PlanBudget(max_iterations=args.iterations, time_budget_s=args.time_budget)
    if scen is None:
        problem = PlanProblem(args.start, args.goal)
        result = planner.plan(world, [problem], budget=budget, seed=args.seed)[0]
        print(json.dumps(_row(None, problem, result)))
        return 0
    if scen and (scen[0].width, scen[0].height) != (grid.width, grid.height):
        log.warning(
            "%s is for a %dx%d map, %s is %dx%d",
            args.scen,
            scen[0].width,
            scen[0].height,
            args.map,
            grid.width,
            grid.height,
        )
    if args.limit is not None:
        scen = scen[: args.limit]
    res = grid.resolution_m
    problems = [
        PlanProblem(
            (grid.origin_x_m + s.start_xy[0] * res, grid.origin_y_m + s.start_xy[1] * res),
            (grid.origin_x_m + s.goal_xy[0] * res, grid.origin_y_m + s.goal_xy[1] * res),
        )
        for s in scen
    ]
    for lo in range(0, len(problems), args.batch_size):
        batch = problems[lo : lo + args.batch_size]
        for k, (problem, result) in enumerate(
            zip(batch, planner.plan(world, batch, budget=budget, seed=args.seed + lo), strict=True)
        ):
            print(json.dumps(_row(lo + k, problem, result)))
        sys.stdout.flush()
    return 0


def _row(index: int | None, problem: Any, result: Any) -> dict[str, Any]:
    row: dict[str, Any] = {} if index is None else {"index": index}
    row["start"] = list(problem.start)
    row["goal"] = list(problem.goal)
    row.update(result.to_json())
    return row
