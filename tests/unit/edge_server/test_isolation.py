"""Faults stay where they happen: an exception in one robot agent of a process stops that robot only
(it holds and says why), an exception while the edge handles one message is counted and the loop goes
on, and a route a robot cannot take (a forged term, a lease too long) is refused and counted, never
locking out the real edge's routes for good."""

from __future__ import annotations

import msgspec
import pytest

from robot_agent.agent import RobotAgent
from robot_agent.fleet import tick_safely
from robot_agent.route import FALLBACK_SILENCE_S, RouteBook
from shared.codec import encode, to_plain
from shared.maps.scenario import load_scenario
from shared.membus import MemoryBus
from shared.messages import Route, Sightings
from shared.transport import Inbox, Received
from tests.support.harness import CROSSING, KEYS, feed, reject_count, still_serving
from tests.support.memfleet import MemFleet as Fleet

S = 1_000_000_000
NOW = 1_800_000_000 * S  # a wall clock (2027): route terms are ms on the edge's clock
TICK_NS = 50_000_000


def _route(seq: int, *, term: int, stamp_ns: int = NOW) -> Route:
    return Route("a", seq, stamp_ns, 0, [(17.0, 8.5), (25.0, 8.5)], 2, 3.0, term=term)


def test_a_forged_term_far_ahead_is_refused() -> None:
    book = RouteBook()
    edge_term = NOW // 1_000_000 - 60_000  # the edge started a minute ago
    assert book.offer(_route(1, term=edge_term), now_ns=NOW, received_wall_ns=NOW)
    forged = _route(2, term=2**62)
    assert not book.offer(forged, now_ns=NOW + 1, received_wall_ns=NOW + 1)
    assert book.rejected_by == {"implausible_term": 1}
    assert book.offer(_route(2, term=edge_term), now_ns=NOW + 2, received_wall_ns=NOW + 2)


def test_a_one_shot_forged_route_does_not_shut_the_real_edge_out_for_good() -> None:
    book = RouteBook()
    edge_term = NOW // 1_000_000 - 60_000
    assert book.offer(_route(1, term=edge_term), now_ns=NOW, received_wall_ns=NOW)
    # a plausible forgery: a term a little ahead of the real one, sent once
    assert book.offer(_route(900, term=edge_term + 10), now_ns=NOW + S, received_wall_ns=NOW + S)
    t = NOW + S
    refused = 0
    while not book.offer(_route(2, term=edge_term), now_ns=t, received_wall_ns=t):
        refused += 1
        t += S  # the real edge re-sends every second
        assert t - NOW < 10 * S, "the real edge's routes stayed shut out"
    assert book.lease is not None and book.lease.route.term == edge_term
    assert refused == round(FALLBACK_SILENCE_S)  # refused (stale) while the forgery looked alive
    assert book.rejected_by == {"stale": refused}


def test_an_exception_in_one_agent_holds_it_and_the_others_keep_driving() -> None:
    scenario = load_scenario(CROSSING)
    bus = MemoryBus()
    agents = {r.robot_id: RobotAgent(r.robot_id, scenario, bus.transport(), seed=1) for r in scenario.robots}
    probe = bus.transport()
    inbox: Inbox[Received] = Inbox()
    probe.subscribe(KEYS.status("a"), inbox)
    edge = bus.transport()
    for rid, agent in agents.items():
        x, y, _ = agent.robot.pose
        edge.put(KEYS.route(rid), encode(Route(rid, 1, NOW, 0, [(x, y), (x + 4.0, y)], 2, 3.0)))
    broken = agents["a"]

    def boom(*_: object, **__: object) -> None:
        raise RuntimeError("a bug in the decision")

    now = NOW
    for k in range(40):
        if k == 10:
            broken.brain.decide = boom  # type: ignore[union-attr,method-assign]
        for agent in agents.values():
            tick_safely(agent, now)
        now += TICK_NS
    assert broken.fault is not None and "a bug in the decision" in broken.fault
    assert broken.mode == "holding" and broken.robot.v_mps == 0.0
    b = agents["b"]
    assert b.fault is None and b.distance_m > 0.5  # the other robot of the process drove on
    seen = [msgspec.msgpack.decode(sample.payload) for sample in inbox.drain()]
    assert any(s["error"].startswith("fault: RuntimeError") and s["mode"] == "holding" for s in seen)
    x0 = broken.robot.x
    for _ in range(10):
        tick_safely(broken, now)
        now += TICK_NS
    assert broken.robot.x == x0  # it holds: never moves again
    for agent in agents.values():
        agent.close()
    probe.close()
    edge.close()


@pytest.fixture
def hall() -> Fleet:
    fleet = Fleet(load_scenario(CROSSING), tasks=False)
    fleet.step(0.5)
    yield fleet  # type: ignore[misc]
    fleet.close()


def test_an_exception_while_the_edge_handles_one_message_is_counted_and_the_loop_goes_on(
    hall: Fleet, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    real = hall.edge.fusion.integrate
    calls = {"n": 0}
    a = hall.agents["a"]
    fatal_seq = a.evidence.seq + 1  # a plausible next seq of a's own run

    def fails_once(s: Sightings, **kwargs: object) -> None:
        calls["n"] += 1
        if s.seq == fatal_seq and s.robot_id == "a":  # the injected fault: one sighting makes fusion raise
            raise ZeroDivisionError("injected")
        real(s, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(hall.edge.fusion, "integrate", fails_once)
    x, y, _ = a.robot.pose
    bad = Sightings("a", fatal_seq, hall.now, x, y, hits=[(x + 1.0, y)], run_ns=a.run_ns)
    feed(hall, KEYS.sightings("a"), encode(bad))
    assert reject_count(hall, "sightings", "handler_error") == 1
    assert any(
        "injected" in r.getMessage() or "handling a sightings" in r.getMessage() for r in caplog.records
    )
    still_serving(hall)  # poses are taken, a goal gets a route
    n = calls["n"]
    hall.step(1.0)
    assert calls["n"] > n  # the robots' own sightings are fused again after the fault


def test_a_route_payload_with_an_overflowing_lease_is_refused_by_the_robot() -> None:
    scenario = load_scenario(CROSSING)
    bus = MemoryBus()
    agent = RobotAgent("a", scenario, bus.transport(), seed=1)
    edge = bus.transport()
    plain = {**to_plain(Route("a", 1, NOW, 0, [(17.0, 8.5), (25.0, 8.5)], 2, 3.0)), "lease_s": 1e300}
    edge.put(KEYS.route("a"), msgspec.msgpack.encode(plain))
    agent.tick(NOW)  # before this issue: OverflowError in the control loop
    assert agent.bad_payloads == {"out_of_range": 1}
    assert agent.routes.lease is None and agent.fault is None
    agent.close()
    edge.close()
