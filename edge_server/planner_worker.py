"""The edge's planning ticks in a worker process, below the loop's CPU priority.

A planning tick (`sa` over every robot that needs a route) is the edge's heaviest work and the least
urgent: robots drive their current routes meanwhile. In the loop's process it shares the interpreter
lock with the loop, and the cores at the same priority with the router, the robots' links and the
loop's own latency-critical work (a sighting's fusion, the repair of the routes it blocks). Here it runs
in one child process that lowers its own priority (`nice`, default +10): the loop takes the CPU the
moment it needs it and no longer waits for the planner to hand back the interpreter lock, while the
planner still gets every cycle nothing else wants.

The child holds the base map's `PlanningWorld` per robot radius, built once (its tables are the costly
part), and derives each map version's world from it with the version's discovered obstacles, which is
all a tick sends besides its problems. `give_way` keeps working across the process boundary through a
shared event: the planner waits between its iterations while the loop repairs routes. A worker that
dies is replaced at the next tick (that tick's robots are planned again after their back-off).
"""

from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import os
import signal
from collections.abc import Sequence
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, Any

from edge_server.planning import PlanBudget, PlanningWorld, PlanProblem, PlanResult
from edge_server.planning.lanes import lane_planner
from shared.geometry import Obstacle
from shared.maps.grid import OccupancyGrid
from shared.maps.lanes import Lane

if TYPE_CHECKING:
    from multiprocessing.synchronize import Event

log = logging.getLogger(__name__)

GIVE_WAY_MAX_S = 0.5  # the planner never waits longer than this at one step (the loop cannot starve it)

# the child's state, set by `_init` (one planner per worker process)
_state: dict[str, Any] = {}


def _init(
    planner: str, grid: OccupancyGrid, clear: Event, nice: int, threads: int, lanes: tuple[Lane, ...]
) -> None:
    # Ctrl-C reaches the terminal's whole process group: the edge stops its worker itself (`shutdown`),
    # and a worker interrupted mid-read would only print a KeyboardInterrupt traceback into the edge's log.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if nice:
        os.nice(nice)
    if threads > 0:
        import torch

        torch.set_num_threads(threads)
    _state.update(planner=lane_planner(planner, lanes), grid=grid, clear=clear, bases={}, derived=None)


def _give_way() -> float:
    import time

    clear = _state["clear"]
    if clear.is_set():
        return 0.0
    t0 = time.perf_counter()
    clear.wait(GIVE_WAY_MAX_S)
    return time.perf_counter() - t0


def _world(radius_m: float, version: int, obstacles: tuple[Obstacle, ...]) -> PlanningWorld:
    bases: dict[float, PlanningWorld] = _state["bases"]
    base = bases.get(radius_m)
    if base is None:
        base = bases[radius_m] = PlanningWorld(_state["grid"], robot_radius_m=radius_m)
    if not obstacles:
        return base
    derived = _state["derived"]
    if derived is None or derived[0] != (radius_m, version):
        derived = _state["derived"] = ((radius_m, version), base.with_obstacles(obstacles))
    world: PlanningWorld = derived[1]
    return world


def _plan(
    radius_m: float,
    version: int,
    obstacles: tuple[Obstacle, ...],
    problems: Sequence[PlanProblem],
    max_iterations: int | None,
    time_budget_s: float | None,
    seed: int,
) -> list[PlanResult]:
    budget = PlanBudget(max_iterations=max_iterations, time_budget_s=time_budget_s, give_way=_give_way)
    results: list[PlanResult] = _state["planner"].plan(
        _world(radius_m, version, obstacles), problems, budget=budget, seed=seed
    )
    return results


def _ready() -> int:
    return os.getpid()


class PlannerWorker:
    """One worker process planning on `grid` with the planner named `planner` (kept to `lanes`, the
    scenario's one-way lanes: edge_server.planning.lanes); `submit` returns a future
    of a tick's results. `hold()` / `release()` make the planner wait between its steps (`give_way`)."""

    def __init__(
        self,
        planner: str,
        grid: OccupancyGrid,
        *,
        nice: int = 10,
        threads: int = 0,
        lanes: Sequence[Lane] = (),
    ) -> None:
        self._ctx = multiprocessing.get_context("spawn")  # never fork a process with network threads
        self._args = (planner, grid, nice, threads, tuple(lanes))
        self._clear = self._ctx.Event()
        self._clear.set()
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self.started = 0  # worker processes started (a replaced worker counts again)
        self.pid: concurrent.futures.Future[int] = self._start()

    def _start(self) -> concurrent.futures.Future[int]:
        planner, grid, nice, threads, lanes = self._args
        self._pool = concurrent.futures.ProcessPoolExecutor(
            1,
            mp_context=self._ctx,
            initializer=_init,
            initargs=(planner, grid, self._clear, nice, threads, lanes),
        )
        self.started += 1
        return self._pool.submit(_ready)  # starts the process now: the first tick finds it warm

    def submit(
        self,
        world: PlanningWorld,
        version: int,
        problems: Sequence[PlanProblem],
        *,
        max_iterations: int | None,
        time_budget_s: float | None,
        seed: int,
    ) -> concurrent.futures.Future[list[PlanResult]]:
        """Plan `problems` on `world` (map `version`: the child derives it once from its base world)."""
        args = (
            world.robot_radius_m,
            version,
            tuple(world.extra_obstacles),
            list(problems),
            max_iterations,
            time_budget_s,
            seed,
        )
        assert self._pool is not None
        try:
            return self._pool.submit(_plan, *args)
        except BrokenProcessPool:
            log.error("the planner worker died; starting a new one")
            self._pool.shutdown(wait=False, cancel_futures=True)
            self.pid = self._start()
            return self._pool.submit(_plan, *args)

    def hold(self) -> None:
        self._clear.clear()

    def release(self) -> None:
        self._clear.set()

    def shutdown(self) -> None:
        """Stop the worker (a tick in flight is waited for, queued ones are cancelled)."""
        self._clear.set()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


__all__ = ["PlannerWorker"]
