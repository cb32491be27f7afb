"""The in-memory edge rig: edge servers and robot agents on one `MemoryBus`, stepped together on a fake
clock, with no network and no thread.

Each `tick` advances the clock one robot tick, ticks the agents, runs one pass of every edge and waits for
a planning tick it started (it finishes within one tick here), so a test reads the state of a whole fleet
at a known instant. `probe` is the test's own transport on the bus; `routes` collects every route sent.
Edge options are `EdgeConfig`'s fields; planning defaults to 60 iterations (`PlanningConfig`). An edge can
be killed (`kill_edge`: its transport closes, as when its process dies) and another added or put in the
first one's place (`add_edge`, `replace_edge`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from edge_server.server import EdgeConfig, EdgeServer, PlanningConfig
from robot_agent.agent import RobotAgent
from shared.codec import decode
from shared.keys import Keys, RobotTopic
from shared.maps import Scenario
from shared.membus import MemoryBus, MemoryTransport
from shared.messages import Route
from shared.transport import Inbox, Received

if TYPE_CHECKING:
    from edge_server.rerun_view import RerunView

TICK_NS = 50_000_000  # the robots' 20 Hz
S_NS = 1_000_000_000
KEYS = Keys("demo")


class MemFleet:
    """An edge (more with `add_edge`) and one agent per scenario robot (or the `robots` named)."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        robots: Sequence[str] | None = None,
        start_ns: int = 10**12,
        seed: int | None = None,
        view: RerunView | None = None,
        **edge_options: Any,
    ) -> None:
        self.scenario = scenario
        self.bus = MemoryBus()
        self.now = start_ns
        self.edges: list[EdgeServer] = []
        self.dead: list[EdgeServer] = []  # killed edges: no longer stepped, stopped at `close`
        self._transports: dict[int, MemoryTransport] = {}  # id(edge) -> its transport
        self.edge_transport = self.bus.transport()
        self.edge = self.add_edge(self.edge_transport, view=view, **edge_options)
        chosen = [r for r in scenario.robots if robots is None or r.robot_id in robots]
        self.agent_transports: dict[str, MemoryTransport] = {}
        self.agents: dict[str, RobotAgent] = {}
        for i, r in enumerate(chosen):
            t = self.agent_transports[r.robot_id] = self.bus.transport()
            self.agents[r.robot_id] = RobotAgent(r.robot_id, scenario, t, seed=i if seed is None else seed)
        self.routes: Inbox[Received] = Inbox()
        self.probe = self.bus.transport()
        self.probe.subscribe(KEYS.all_robots(RobotTopic.ROUTE), self.routes)

    def add_edge(
        self,
        transport: MemoryTransport | None = None,
        *,
        offset_ns: int = 0,
        view: RerunView | None = None,
        **options: Any,
    ) -> EdgeServer:
        """One more edge on the bus, activated, its clock `offset_ns` off the fleet's."""
        options.setdefault("planning", PlanningConfig(iterations=60))
        transport = transport or self.bus.transport()
        edge = EdgeServer(
            transport, self.scenario, EdgeConfig(**options), view=view, clock_ns=lambda: self.now + offset_ns
        )
        edge.activate()
        self.edges.append(edge)
        self._transports[id(edge)] = transport
        return edge

    def kill_edge(self, edge: EdgeServer) -> None:
        """`edge`'s process is gone: its transport closes (its token disappears), it is no longer stepped."""
        self._transports[id(edge)].close()
        self.edges.remove(edge)
        self.dead.append(edge)

    def replace_edge(self, new: EdgeServer) -> None:
        """`new` takes the first edge's place (a restart on the same bus), activated; the old one is not
        stepped."""
        new.activate()
        self.edges[self.edges.index(self.edge)] = new
        self.edge = new

    def tick(self, *, agents: bool = True) -> None:
        self.now += TICK_NS
        if agents:
            for a in self.agents.values():
                a.tick(self.now)
        for e in self.edges:
            e.step()
            e.wait_planning()  # a planning tick finishes within one tick here

    def step(self, seconds: float) -> None:
        for _ in range(int(seconds * S_NS / TICK_NS)):
            self.tick()

    def routes_for(self, robot_id: str) -> list[Route]:
        """The routes sent to `robot_id` since the last call (drains `routes` of every robot's)."""
        return [r for r in self.drain_routes() if r.robot_id == robot_id]

    def drain_routes(self) -> list[Route]:
        return [decode(r.payload, expected=Route) for r in self.routes.drain()]

    def close(self) -> None:
        for e in [*self.edges, *self.dead]:
            e.stop()
        for a in self.agents.values():
            a.close()
        self.probe.close()
