"""`edgefleet bench tick`: a robot's control tick with the compiled kernels against their numpy twins.

Two identical fleets of `--robots` robots on one scenario (default warehouse-large, 100 robots), each on
its own in-memory bus with its own edge server planning their routes during `--warmup` rounds; then the
edges stop (a fleet view of the robots' true poses stands in for theirs) and `--rounds` rounds are ticked
alternately, one round of the fleet running `robot_agent.kernels` and one of the fleet running their
numpy twins (`kernels.numpy_twins()`), timing each robot tick's thread CPU. After every round the two
fleets' poses, modes and commands are compared: the kernels are meant to change the time and nothing
else. Both timings include the in-memory bus delivering what the robots publish.
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import time
from typing import Any

from tqdm import tqdm

from robot_agent import kernels
from robot_agent.agent import AgentConfig, RobotAgent
from robot_agent.fleet import spawn_starts
from shared.codec import encode
from shared.keys import Keys
from shared.maps.scenario import Scenario, load_scenario
from shared.membus import MemoryBus
from shared.messages import FleetView

log = logging.getLogger(__name__)

TICK_NS = 100_000_000  # 10 Hz


class _Fleet:
    """`n` robots (r1..rN, the scenario's own first) and an edge server on one in-memory bus."""

    def __init__(self, scenario: Scenario, n: int) -> None:
        from edge_server.server import EdgeConfig, EdgeServer, PlanningConfig

        known = {r.robot_id: r.start for r in scenario.robots}
        ids = [f"r{k + 1}" for k in range(n)]
        extra = [i for i in ids if i not in known]
        spawned = spawn_starts(scenario, len(extra), taken=[s[:2] for s in known.values()])
        starts = dict(known) | dict(zip(extra, spawned, strict=True))
        self.bus = MemoryBus()
        self.now = [10**18]
        self.edge: EdgeServer | None = EdgeServer(
            self.bus.transport(),
            scenario,
            EdgeConfig(planning=PlanningConfig(iterations=60, time_budget_s=1e6)),
            clock_ns=lambda: self.now[0],
        )
        self.edge.activate()
        cfg = AgentConfig(rate_hz=10, pose_rate_hz=10, others_from="edge")
        self.agents = [
            RobotAgent(i, scenario, self.bus.transport(), config=cfg, seed=k, start=starts[i])
            for k, i in enumerate(ids)
        ]
        self._view_tx = self.bus.transport()
        self._view_key = Keys("demo").fleet_view()

    def warm_round(self) -> None:
        self.now[0] += TICK_NS
        for a in self.agents:
            a.tick(self.now[0])
        assert self.edge is not None
        self.edge.step()
        self.edge.wait_planning()  # the round's plans land before the next round, as in real time

    def stop_edge(self) -> None:
        if self.edge is not None:
            self.edge.stop()
            self.edge = None

    def round(self) -> float:
        """One round without the edge; the robots' thread CPU, s."""
        self.now[0] += TICK_NS
        rows = [(a.robot_id, *a.robot.pose, a.robot.params.radius_m) for a in self.agents]
        self._view_tx.put(self._view_key, encode(FleetView(self.now[0], rows)))
        t0 = time.thread_time()
        for a in self.agents:
            a.tick(self.now[0])
        return time.thread_time() - t0

    def state(self) -> list[Any]:
        return [(a.robot.pose, a.mode, a.last_command) for a in self.agents]

    def modes(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for a in self.agents:
            out[a.mode] = out.get(a.mode, 0) + 1
        return out

    def close(self) -> None:
        self.stop_edge()
        for a in self.agents:
            a.close()


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    kernels.warm_up()
    compiled, twins = _Fleet(scenario, args.robots), _Fleet(scenario, args.robots)
    try:
        for _ in tqdm(range(args.warmup), desc="warm-up (edges plan routes)", disable=args.quiet):
            compiled.warm_round()
            with kernels.numpy_twins():
                twins.warm_round()
        compiled.stop_edge()
        twins.stop_edge()
        cpu = {"compiled": 0.0, "numpy": 0.0}
        diverged_at: int | None = None
        for k in tqdm(range(args.rounds), desc="timed rounds", disable=args.quiet):
            cpu["compiled"] += compiled.round()
            with kernels.numpy_twins():
                cpu["numpy"] += twins.round()
            if diverged_at is None and compiled.state() != twins.state():
                diverged_at = k
        ticks = args.rounds * args.robots
        ms = {name: 1e3 * s / ticks for name, s in cpu.items()}
        result = {
            "benchmark": "tick",
            "command": f"edgefleet bench tick --robots {args.robots} --warmup {args.warmup} --rounds {args.rounds}",
            "scenario": str(args.scenario),
            "robots": args.robots,
            "rounds": args.rounds,
            "tick_cpu_ms_compiled": ms["compiled"],
            "tick_cpu_ms_numpy": ms["numpy"],
            "ratio_compiled_to_numpy": ms["compiled"] / ms["numpy"],
            "identical": diverged_at is None,
            "diverged_at_round": diverged_at,
            "modes": compiled.modes(),
            "collisions": sum(a.collisions_obstacle for a in compiled.agents),
            "python": platform.python_version(),
            "machine": platform.machine(),
        }
    finally:
        compiled.close()
        twins.close()
    print(
        f"robot tick CPU over {args.rounds} rounds of {args.robots} robots: compiled kernels "
        f"{ms['compiled']:.3f} ms, numpy twins {ms['numpy']:.3f} ms, ratio {result['ratio_compiled_to_numpy']:.2f}; "
        f"fleets identical: {'yes' if diverged_at is None else f'no, from round {diverged_at}'}; "
        f"modes {result['modes']}"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    if diverged_at is not None:
        log.error("the compiled kernels changed the robots' behaviour from round %d on", diverged_at)
        return 1
    return 0
