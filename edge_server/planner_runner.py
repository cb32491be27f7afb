"""Where the edge's planning ticks run: one worker thread, or with `PlanningConfig.process` a child
process below the loop's CPU priority (edge_server.planner_worker). One tick is in flight at a time;
its results come back as a future the loop polls.

While the loop checks and repairs the routes a map change blocks (the latency-critical path from a
sighting to a new route), the planner gives way (`urgent`): `sa` waits between its iterations
(`PlanBudget.give_way`), so the two do not share the interpreter lock (a thread) or the cores (either)
during the repair.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import threading
import time
from collections.abc import Iterator, Sequence

from edge_server.config import PlanningConfig
from edge_server.planner_worker import GIVE_WAY_MAX_S, PlannerWorker
from edge_server.planning import PlanBudget, PlanningWorld, PlanProblem, PlanResult
from edge_server.planning.lanes import lane_planner
from shared.maps.grid import OccupancyGrid
from shared.maps.lanes import Lane

Tick = concurrent.futures.Future[list[PlanResult]]


class PlannerRunner:
    """Runs the planning ticks of `cfg.planner` on `grid` (the module docstring)."""

    def __init__(
        self, cfg: PlanningConfig, grid: OccupancyGrid, *, seed: int, lanes: Sequence[Lane] = ()
    ) -> None:
        self._cfg = cfg
        self._seed = seed
        self.planner = lane_planner(cfg.planner, lanes)
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="planner")
        self._clear = threading.Event()  # set: the planner may run; cleared while the loop repairs
        self._clear.set()
        self.worker = (
            PlannerWorker(cfg.planner, grid, nice=cfg.nice, threads=cfg.threads, lanes=lanes)
            if cfg.process
            else None
        )
        self.inflight: Tick | None = None
        """The planning tick in flight, if any."""

    def submit(self, world: PlanningWorld, version: int, problems: Sequence[PlanProblem]) -> Tick:
        """Start a tick planning `problems` on `world` (map `version`); it is the one in flight."""
        cfg = self._cfg
        if self.worker is not None:
            self.inflight = self.worker.submit(
                world,
                version,
                problems,
                max_iterations=cfg.iterations,
                time_budget_s=cfg.time_budget_s,
                seed=self._seed,
            )
        else:
            budget = PlanBudget(
                max_iterations=cfg.iterations, time_budget_s=cfg.time_budget_s, give_way=self.give_way
            )
            self.inflight = self._pool.submit(
                self.planner.plan, world, problems, budget=budget, seed=self._seed
            )
        return self.inflight

    def take_done(self) -> Tick | None:
        """The tick in flight once it is done (then none is in flight), else None."""
        fut = self.inflight
        if fut is None or not fut.done():
            return None
        self.inflight = None
        return fut

    def abandon(self) -> None:
        """Forget the tick in flight: its result, if it comes, is ignored."""
        self.inflight = None

    def wait(self, timeout_s: float | None = None) -> None:
        """Wait (at most `timeout_s`) for the tick in flight, if any, to finish."""
        if self.inflight is not None:
            concurrent.futures.wait([self.inflight], timeout=timeout_s)

    def give_way(self) -> float:
        """The planner's `PlanBudget.give_way`: wait while the loop does urgent work; the seconds waited."""
        if self._clear.is_set():
            return 0.0
        t0 = time.perf_counter()
        self._clear.wait(GIVE_WAY_MAX_S)
        return time.perf_counter() - t0

    @contextlib.contextmanager
    def urgent(self) -> Iterator[None]:
        """Hold the planner at its next step for the duration (it runs on when this ends)."""
        self._clear.clear()
        if self.worker is not None:
            self.worker.hold()
        try:
            yield
        finally:
            self._clear.set()
            if self.worker is not None:
                self.worker.release()

    def shutdown(self) -> None:
        """Stop the planner worker (a tick in flight is waited for, queued ones are cancelled)."""
        self._clear.set()
        self._pool.shutdown(wait=True, cancel_futures=True)
        if self.worker is not None:
            self.worker.shutdown()


__all__ = ["PlannerRunner", "Tick"]
