"""Running several robot agents in one process: start poses for robots the scenario does not list, and
the fixed-rate loop that ticks every agent from one thread.
"""

from __future__ import annotations

import logging
import math
import os
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from robot_agent.agent import RobotAgent
from shared.host import raise_thread_priority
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


EXTRA_ID = re.compile(r"r([1-9][0-9]*)")


def extra_slot(robot_id: str, listed: int) -> int:
    """The start slot of a robot the scenario does not list, from its id alone: `r<k>` takes slot
    k - listed - 1 of `spawn_starts`' sequence, the cell `--count k` gives it. So every process and host
    places a robot on the same cell however the fleet is split into processes."""
    m = EXTRA_ID.fullmatch(robot_id)
    if m is None or int(m.group(1)) <= listed:
        raise ValueError(
            f"robot {robot_id!r} is not in the scenario: a robot the scenario does not list is named r<k> "
            f"with k > {listed} (the robots it lists), and k fixes its start cell"
        )
    return int(m.group(1)) - listed - 1


def starts_by_id(scenario: Scenario, ids: Sequence[str]) -> dict[str, tuple[float, float, float]]:
    """Each robot's start pose: the scenario's own for the robots it lists, else the cell of its slot
    (`extra_slot`) among `spawn_starts` of the scenario. Deterministic in the ids alone; raises ValueError
    for an id that has no slot, or when the map has no room for the slots."""
    known = {r.robot_id: r.start for r in scenario.robots}
    slots = {i: extra_slot(i, len(known)) for i in ids if i not in known}
    taken = [start[:2] for start in known.values()]
    spawned = spawn_starts(scenario, max(slots.values()) + 1, taken=taken) if slots else []
    return {i: known[i] if i in known else spawned[slots[i]] for i in ids}


REALTIME_IDLE_SHARE = 0.1  # of each period, the least a loop under SCHED_FIFO sleeps


def tick_safely(agent: RobotAgent, now_ns: int) -> None:
    """`agent.tick(now_ns)`; an exception in it is logged and the agent holds from then on
    (`RobotAgent.fail`), so the other agents of the process keep running."""
    try:
        agent.tick(now_ns)
    except Exception as err:  # one robot's fault must not stop the others of its process
        if agent.fault is None:
            log.exception("%s: its control step failed: it holds where it is from now on", agent.robot_id)
            agent.fail(err)
        else:  # even holding failed: nothing more to do for it than to say so, once
            log.debug("%s: holding failed too", agent.robot_id, exc_info=True)


def run_loop(
    agents: Sequence[RobotAgent],
    *,
    rate_hz: float,
    stop: threading.Event,
    duration_s: float = 0.0,
    log_every_s: float = 10.0,
    priority: int = 0,
    phase: float | None = None,
) -> int:
    """Tick every agent at `rate_hz` until `stop` is set or `duration_s` (> 0) has passed; returns ticks.

    Keeps a fixed rate: it sleeps until the next tick's time. A round that ends late (an overrun, logged
    at most every 10 s) is followed at once by the next, which keeps the schedule: a late round costs
    no tick as long as the rounds fit in their periods on average. A round that ends a whole period
    or more late starts the schedule again from then (no burst of catch-up rounds).

    `priority` (1-99; 0 leaves the thread as it is) runs the loop's thread under SCHED_FIFO at that
    priority, as a robot's real-time control loop runs: on a busy host a normal thread that wakes for
    its next round can wait tens of milliseconds for a core. A raised loop still leaves
    `REALTIME_IDLE_SHARE` of each period idle, a round late or not, so a loop that cannot keep up never
    takes a whole core from the normal threads; it goes back to normal priority when it ends.

    `phase` (0 <= phase < 1) puts the rounds on a grid of the wall clock: each round starts `phase`
    periods after a whole multiple of the period since the epoch, and a round a period or more late
    waits for the next slot of that grid. Loops of one host given different phases (k / K for K
    processes) take turns instead of holding every core at once, which under SCHED_FIFO leaves a core
    to the normal threads (the router's, the edge's) while a loop runs. None (the default): the first
    round starts at once, and a very late one starts the schedule again from then.
    """
    if phase is not None and not (math.isfinite(phase) and 0.0 <= phase < 1.0):
        raise ValueError(f"loop phase must be in [0, 1), got {phase}")
    period_s = 1.0 / rate_hz
    start = _first_round(period_s, phase, stop)
    raised = priority > 0 and raise_thread_priority(priority, "the control loop", log=log)
    log.info("control loop: %d robot(s) at %g Hz", len(agents), rate_hz)  # its first round now
    deadline = start + duration_s if duration_s > 0 else math.inf
    schedule = _Schedule(period_s, phase, next_tick=start, next_overrun_log=start)
    next_log = start
    ticks = 0
    tick_cpu_s = 0.0  # this thread's CPU time in the agents' ticks
    try:
        while not stop.is_set():
            now = time.monotonic()
            if now >= deadline:
                break
            if now >= next_log:
                _log_agents(agents)
                next_log = now + log_every_s
            tick_cpu_s += _tick_round(agents)
            ticks += 1
            schedule.round_done(now, len(agents))
            wait_s = min(schedule.next_tick, deadline) - time.monotonic()
            stop.wait(max(REALTIME_IDLE_SHARE * period_s, wait_s) if raised else max(0.0, wait_s))
    finally:
        if raised:  # back to normal for what this thread does next (closing the sessions)
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if ticks and agents:
        _log_summary(ticks, len(agents), tick_cpu_s, schedule.overruns)
    return ticks


def _log_summary(ticks: int, robots: int, tick_cpu_s: float, overruns: int) -> None:
    log.info(
        "control loop: %d rounds, %.3f ms CPU per robot tick, %d overruns",
        ticks,
        1e3 * tick_cpu_s / (ticks * robots),
        overruns,
    )


def _tick_round(agents: Sequence[RobotAgent]) -> float:
    """Tick every agent once; returns this thread's CPU time in their ticks (s)."""
    cpu0 = time.thread_time()
    for agent in agents:
        # each robot's tick is stamped when it runs: what it measures and publishes is of then
        tick_safely(agent, time.time_ns())
    return time.thread_time() - cpu0


def _first_round(period_s: float, phase: float | None, stop: threading.Event) -> float:
    """When the first round starts (monotonic clock): now, or on a phase grid its first slot from now,
    waited for."""
    start = time.monotonic()
    if phase is not None:
        start += (phase * period_s - time.time()) % period_s
        stop.wait(start - time.monotonic())
    return start


@dataclass
class _Schedule:
    """When the loop's next round is due, and its overruns (logged at most every 10 s)."""

    period_s: float
    phase: float | None
    next_tick: float
    next_overrun_log: float
    overruns: int = 0

    def round_done(self, round_start: float, robots: int) -> None:
        """Book the round that started at `round_start` and has just ended."""
        period_s = self.period_s
        self.next_tick += period_s
        after = time.monotonic()
        if after <= self.next_tick:
            return
        self.overruns += 1
        if after >= self.next_overrun_log:
            log.warning(
                "control loop overran its %.0f ms period (%d times so far; this round took %.1f ms "
                "for %d robots)",
                period_s * 1e3,
                self.overruns,
                (after - round_start) * 1e3,
                robots,
            )
            self.next_overrun_log = after + 10.0
        if after - self.next_tick >= period_s:  # a period or more behind: no burst of catch-up rounds
            # restart the phase here, or on a phase grid wait for its next slot
            self.next_tick = (
                after
                if self.phase is None
                else self.next_tick + period_s * math.ceil((after - self.next_tick) / period_s)
            )


def _log_agents(agents: Sequence[RobotAgent]) -> None:
    for agent in agents:
        x, y, theta = agent.pose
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


__all__ = [
    "EXTRA_ID",
    "REALTIME_IDLE_SHARE",
    "extra_slot",
    "raise_thread_priority",
    "run_loop",
    "spawn_starts",
    "starts_by_id",
    "tick_safely",
]
