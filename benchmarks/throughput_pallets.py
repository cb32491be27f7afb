"""Pallets left in the aisles: hidden obstacles for `edgefleet bench throughput`, so that its runs time
the edge's answer to sightings (a route a discovered pallet blocks is repaired) as well as to goals.

`pallet_scenario` writes a copy of a scenario TOML with `count` hidden 1 m boxes. Each stands on free
floor (a disc of its half-diagonal and a margin round its centre is clear of the map), at least
`station_clear_m` from every station and parking spot, and leaves every station and spot reachable from
every other by a robot kept the safety distance from everything (the grid's free cells, inflated by the
robot radius plus the safety distance, stay one connected region holding all of them). Positions are drawn from a seeded
generator, so a sweep's runs all meet the same pallets. The robots' start cells avoid them
(robot_agent.fleet.spawn_starts keeps a metre from hidden obstacles). The map itself does not change:
the edge learns of a pallet only when a robot's sensor sees it.
"""

from __future__ import annotations

import math
import random
import re
from pathlib import Path

import numpy as np
from scipy import ndimage

from shared.geometry import ConvexPolygon
from shared.maps.scenario import DEFAULT_ROBOT_RADIUS_M, Scenario, load_scenario

PALLET_M = 1.0
_TRIES = 400  # random positions tried per pallet


def pallet_positions(
    scenario: Scenario,
    count: int,
    *,
    seed: int = 0,
    safety_m: float = 0.3,
    station_clear_m: float = 2.0,
) -> list[tuple[float, float]]:
    """The centres of `count` pallets placed by the rules of the module docstring; ValueError when the
    floor has no room for that many."""
    from edge_server.planning import PlanningWorld

    grid = scenario.grid
    radius = max((r.radius_m for r in scenario.robots), default=DEFAULT_ROBOT_RADIUS_M)
    stops = (*scenario.stations, *scenario.parking)  # where robots stop: stations and parking spots
    stations = np.array([s.position for s in stops], dtype=float).reshape(-1, 2)
    stand = PlanningWorld(grid, robot_radius_m=PALLET_M * math.sqrt(0.5) + 0.1)
    cells = stand.cell_centres().reshape(-1, 2)
    ok = stand.points_free(cells)
    if len(stations):
        ok &= np.min(np.linalg.norm(cells[:, None] - stations[None], axis=2), axis=1) >= station_clear_m
    candidates = cells[ok]
    rng = random.Random(seed)
    chosen: list[tuple[float, float]] = []
    boxes: list[ConvexPolygon] = []
    base = PlanningWorld(grid, robot_radius_m=radius + safety_m)
    for k in range(count):
        for _ in range(_TRIES):
            x, y = candidates[rng.randrange(len(candidates))]
            if any(math.dist((x, y), c) < 2 * PALLET_M for c in chosen):
                continue
            box = pallet((float(x), float(y)))
            if _stations_connected(base.with_obstacles([*boxes, box]), stations):
                chosen.append((float(x), float(y)))
                boxes.append(box)
                break
        else:
            raise ValueError(f"no room for pallet {k + 1} of {count} on {scenario.name}")
    return chosen


def pallet(centre: tuple[float, float]) -> ConvexPolygon:
    """The 1 m box of a pallet centred at `centre`."""
    h = PALLET_M / 2
    return ConvexPolygon.rectangle(centre[0] - h, centre[1] - h, centre[0] + h, centre[1] + h)


def _stations_connected(world: object, stations: np.ndarray) -> bool:
    from edge_server.planning import PlanningWorld

    assert isinstance(world, PlanningWorld)
    labels, _ = ndimage.label(~world.search_blocked)
    h, w = labels.shape
    seen = set()
    for x, y in stations:
        col, row = world.cell_of((x, y))
        if not (0 <= col < w and 0 <= row < h) or labels[row, col] == 0:
            return False
        seen.add(int(labels[row, col]))
    return len(seen) <= 1


def pallet_scenario(path: Path, count: int, out_dir: Path, *, seed: int = 0, safety_m: float = 0.3) -> Path:
    """A copy of scenario `path` in `out_dir` with `count` pallets as hidden obstacles (module
    docstring); its map file is named by its absolute path. `path` itself when `count` is 0."""
    if count <= 0:
        return path
    scenario = load_scenario(path)
    centres = pallet_positions(scenario, count, seed=seed, safety_m=safety_m)
    text = path.read_text()
    map_file = re.search(r'^file\s*=\s*"([^"]+)"', text, flags=re.MULTILINE)
    if map_file is None:
        raise ValueError(f"{path}: its [map] names no file")
    absolute = (path.parent / map_file.group(1)).resolve()
    text = text[: map_file.start(1)] + absolute.as_posix() + text[map_file.end(1) :]
    h = PALLET_M / 2
    blocks = [
        f'\n[[hidden_obstacles]]  # pallet {k + 1}\nkind = "box"\n'
        f"min = [{x - h:.2f}, {y - h:.2f}]\nmax = [{x + h:.2f}, {y + h:.2f}]\n"
        for k, (x, y) in enumerate(centres)
    ]
    out = out_dir / f"{path.stem}-pallets{count}.toml"
    out.write_text(text + "\n# added by benchmarks.throughput_pallets\n" + "".join(blocks))
    load_scenario(out)  # the copy must load: a mistake here is ours, said before any process starts
    return out


__all__ = ["PALLET_M", "pallet", "pallet_positions", "pallet_scenario"]
