"""Running several robot agents in one process: start poses for robots the scenario does not list, and
the fixed-rate loop that ticks every agent from one thread.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Sequence

import numpy as np
from scipy.ndimage import distance_transform_edt

from robot_agent.agent import RobotAgent
from shared.maps.scenario import Scenario

log = logging.getLogger(__name__)


def spawn_starts(
    scenario: Scenario,
    count: int,
    *,
    taken: Sequence[tuple[float, float]] = (),
    clearance_m: float = 1.0,
) -> list[tuple[float, float, float]]:
    """`count` start poses (x_m, y_m, heading_rad = 0) at free cell centres, deterministic and well apart.

    Candidates are cells at least `clearance_m` from every blocked cell and hidden obstacle; each new
    start is the candidate farthest from the starts already taken (`taken` and the earlier new ones;
    ties go to the lowest row, then column). Raises ValueError when the map has no room left.
    """
    grid = scenario.grid
    free = ~grid.blocked()
    clear_m = distance_transform_edt(free) * grid.resolution_m - 0.5 * grid.resolution_m
    rows, cols = np.nonzero(clear_m >= clearance_m)
    centres = grid.cell_center(np.stack([cols, rows], axis=1))
    ok = np.ones(len(centres), dtype=bool)
    for obstacle in scenario.hidden_obstacles:
        ok &= obstacle.signed_distance(centres) >= clearance_m
    centres = centres[ok]
    chosen = [np.asarray(xy, dtype=np.float64) for xy in taken]
    starts: list[tuple[float, float, float]] = []
    for _ in range(count):
        if not len(centres):
            raise ValueError(f"no free cell {clearance_m} m clear of obstacles is left for another robot")
        if chosen:
            d = np.min(np.linalg.norm(centres[:, None, :] - np.array(chosen)[None, :, :], axis=2), axis=1)
            i = int(np.argmax(d))
        else:
            i = 0
        x, y = (float(v) for v in centres[i])
        if chosen and d[i] < 2.0 * clearance_m:
            raise ValueError(f"no room for another robot: the best free cell is {d[i]:.2f} m from a robot")
        starts.append((x, y, 0.0))
        chosen.append(centres[i])
        centres = np.delete(centres, i, axis=0)
    return starts


def run_loop(
    agents: Sequence[RobotAgent],
    *,
    rate_hz: float,
    stop: threading.Event,
    duration_s: float = 0.0,
    log_every_s: float = 10.0,
) -> int:
    """Tick every agent at `rate_hz` until `stop` is set or `duration_s` (> 0) has passed; returns ticks.

    Keeps a fixed rate: it sleeps until the next tick's time. A round that ends late (an overrun, logged
    at most every 10 s) is followed at once by the next, which keeps the schedule: a late round costs
    no tick as long as the rounds fit in their periods on average. A round that ends a whole period
    or more late starts the schedule again from then (no burst of catch-up rounds).
    """
    period_s = 1.0 / rate_hz
    start = time.monotonic()
    deadline = start + duration_s if duration_s > 0 else math.inf
    next_tick = start
    next_log = start
    overruns = 0
    next_overrun_log = start
    ticks = 0
    tick_cpu_s = 0.0  # this thread's CPU time in the agents' ticks
    while not stop.is_set():
        now = time.monotonic()
        if now >= deadline:
            break
        if now >= next_log:
            for agent in agents:
                _log_agent(agent)
            next_log = now + log_every_s
        cpu0 = time.thread_time()
        for agent in agents:
            # each robot's tick is stamped when it runs: what it measures and publishes is of that moment
            agent.tick(time.time_ns())
        tick_cpu_s += time.thread_time() - cpu0
        ticks += 1
        next_tick += period_s
        after = time.monotonic()
        if after > next_tick:
            overruns += 1
            if after >= next_overrun_log:
                log.warning(
                    "control loop overran its %.0f ms period (%d times so far; this round took %.1f ms for "
                    "%d robots)",
                    period_s * 1e3,
                    overruns,
                    (after - now) * 1e3,
                    len(agents),
                )
                next_overrun_log = after + 10.0
            if after - next_tick >= period_s:  # a period or more behind: restart the phase here
                next_tick = after
        stop.wait(max(0.0, min(next_tick, deadline) - time.monotonic()))
    if ticks and agents:
        log.info(
            "control loop: %d rounds, %.3f ms CPU per robot tick, %d overruns",
            ticks,
            1e3 * tick_cpu_s / (ticks * len(agents)),
            overruns,
        )
    return ticks


def _log_agent(agent: RobotAgent) -> None:
    x, y, theta = agent.robot.pose
    log.info(
        "%s: %s at (%.2f, %.2f) heading %.0f deg, goals reached %d, %.1f m driven",
        agent.robot_id,
        agent.mode,
        x,
        y,
        math.degrees(theta),
        agent.goals_reached,
        agent.distance_m,
    )


__all__ = ["run_loop", "spawn_starts"]
