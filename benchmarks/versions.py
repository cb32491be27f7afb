"""`edgefleet bench versions`: planning on a fused map version, from the base map's tables against from
scratch, in the same run.

The fleet's map changes by discovered obstacles, and each fused map version is a new planning world on
the base map (`PlanningWorld.with_obstacles`). Two things the planners build per world are measured on
`--versions` versions of a scenario's map, each with its own `--obstacles` discovered boxes (0.5 m, on
random free cells), after the base map's own tables were warmed by
`--problems` plans, as in a running fleet. Each problem runs from a random free cell to one of the
scenario's stations:

- the visibility graph: `--problems` problems planned with the graph derived from the base map's
  (`visgraph.VersionGraph`) against a graph built from scratch on the version (`_polygon_graph`, what
  every version used to get); their path lengths must agree;
- the annealer's obstacle field: the base map's field and the discovered obstacles' beside it
  (`sa_field.FieldCache`) against the whole map's field built again.

The two sides of each version run alternately first. Reports per side the median over the versions and
the ratio.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.planning import PlanningWorld, PlanProblem, make_planner
from edge_server.planning.sa_config import SAConfig
from edge_server.planning.sa_field import FieldCache
from edge_server.planning.visgraph import _GRAPHS, _polygon_graph
from shared.geometry import ConvexPolygon
from shared.maps.scenario import load_scenario

log = logging.getLogger(__name__)

BOX_M = 0.5


def _problems(
    world: PlanningWorld, rng: np.random.Generator, n: int, goals: list[tuple[float, float]]
) -> list[PlanProblem]:
    """From random free cells to the scenario's stations (random free cells where it has none)."""
    free = np.argwhere(~world.search_blocked)
    starts = [world.cell_centre(int(c), int(r)) for r, c in free[rng.choice(len(free), size=n)]]
    if not goals:
        goals = [world.cell_centre(int(c), int(r)) for r, c in free[rng.choice(len(free), size=n)]]
    return [PlanProblem(s, goals[int(rng.integers(len(goals)))]) for s in starts]


def _boxes(world: PlanningWorld, rng: np.random.Generator, n: int) -> list[ConvexPolygon]:
    free = np.argwhere(~world.search_blocked)
    out = []
    for r, c in free[rng.choice(len(free), size=n, replace=False)]:
        x, y = world.cell_centre(int(c), int(r))
        out.append(ConvexPolygon.rectangle(x - BOX_M / 2, y - BOX_M / 2, x + BOX_M / 2, y + BOX_M / 2))
    return out


def _plan(world: PlanningWorld, problems: list[PlanProblem]) -> tuple[float, list[float | None]]:
    t0 = time.perf_counter()
    got = make_planner("visibility").plan(world, problems)
    return time.perf_counter() - t0, [r.length_m if r.ok else None for r in got]


def measure(
    scenario: Path, versions: int, obstacles: int, problems: int, radius_m: float, seed: int
) -> dict[str, Any]:
    spec = load_scenario(scenario)
    base = PlanningWorld(spec.grid, robot_radius_m=radius_m)
    goals = [s.position for s in spec.stations if base.point_free(s.position)]
    rng = np.random.default_rng(seed)
    _plan(base, _problems(base, rng, problems, goals))  # the base map's rows, as a running fleet has them
    fields = FieldCache(SAConfig())
    fields.field(base)
    times: dict[str, list[float]] = {
        "graph_derived": [],
        "graph_scratch": [],
        "field_summed": [],
        "field_whole": [],
    }
    mismatches = 0
    for v in range(versions):
        extras = _boxes(base, rng, obstacles)
        todo = _problems(base, rng, problems, goals)
        lengths = {}
        for side in ("derived", "scratch") if v % 2 == 0 else ("scratch", "derived"):
            world = base.with_obstacles(extras)
            if side == "scratch":
                _GRAPHS[world] = _polygon_graph(world)  # what every version got before VersionGraph
            t, lengths[side] = _plan(world, todo)
            times[f"graph_{side}"].append(t)
        mismatches += sum(
            (a is None) != (b is None) or (a is not None and b is not None and abs(a - b) > 1e-6)
            for a, b in zip(lengths["derived"], lengths["scratch"], strict=True)
        )
        for side in ("summed", "whole") if v % 2 == 0 else ("whole", "summed"):
            world = base.with_obstacles(extras)
            t0 = time.perf_counter()
            if side == "summed":
                fields.field(world)
            else:
                one = FieldCache(SAConfig())
                one._build(world, world.convex_obstacles(**one._inflation(world)), world.bounds)
            times[f"field_{side}"].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    return {
        "scenario": str(scenario),
        "versions": versions,
        "obstacles": obstacles,
        "problems": problems,
        "radius_m": radius_m,
        "graph_derived_s": med["graph_derived"],
        "graph_scratch_s": med["graph_scratch"],
        "graph_ratio": med["graph_scratch"] / med["graph_derived"],
        "field_summed_s": med["field_summed"],
        "field_whole_s": med["field_whole"],
        "field_ratio": med["field_whole"] / med["field_summed"],
        "length_mismatches": mismatches,
        "times_s": times,
    }


def run(args: argparse.Namespace) -> int:
    if min(args.versions, args.obstacles, args.problems) < 1 or not args.radius >= 0:
        log.error("--versions, --obstacles and --problems must be at least 1 and --radius at least 0")
        return 2
    try:
        out = measure(args.scenario, args.versions, args.obstacles, args.problems, args.radius, args.seed)
    except (OSError, ValueError) as exc:
        log.error("bench versions: %s", exc)
        return 2
    n = out["problems"]
    print(f"{out['versions']} map versions of {out['scenario']}, {out['obstacles']} discovered boxes each:")
    print(
        f"  visibility, {n} problems: derived {out['graph_derived_s'] * 1e3:.1f} ms, "
        f"from scratch {out['graph_scratch_s'] * 1e3:.1f} ms ({out['graph_ratio']:.1f}x); "
        f"{out['length_mismatches']} path lengths differ"
    )
    print(
        f"  sa obstacle field: summed {out['field_summed_s'] * 1e3:.1f} ms, "
        f"whole {out['field_whole_s'] * 1e3:.1f} ms ({out['field_ratio']:.1f}x)"
    )
    if args.json is not None:
        out["command"] = (
            f"edgefleet bench versions --scenario {args.scenario} --versions {args.versions} "
            f"--obstacles {args.obstacles} --problems {args.problems} --radius {args.radius:g} --seed {args.seed}"
        )
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if out["length_mismatches"] == 0 else 1


__all__ = ["measure", "run"]
