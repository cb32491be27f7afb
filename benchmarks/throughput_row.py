"""One `bench throughput` run's row: what the edge's own metrics add to the watch's figures, and the
run's summary line."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from benchmarks.fleet_logs import loop_summary


def edge_stats(m: dict[str, Any]) -> dict[str, Any]:
    """The planner's tick time and batch sizes and the latencies the edge measured (its metrics JSON)."""

    def p(block: Any, q: str) -> float | None:
        return block.get(q) if isinstance(block, dict) else None

    goal = (m.get("goal_to_route_s") or {}).get("robot")
    sighting = (m.get("sighting_to_route_s") or {}).get("robot")
    plan, batch = m.get("plan_time_s"), m.get("plan_batch")
    quick, quick_batch = m.get("quick_time_s"), m.get("quick_batch")
    return {  # the edge's own figures cover its whole run, start-up included (`edge_` prefix)
        "edge_goal_to_route_p99_s": p(goal, "p99"),
        "edge_goal_to_route_count": p(goal, "count") or 0,
        # sighting→route: only the edge tells a sighting's route from a pose-caused replan (the stamps
        # alike); its robots report each such route's cause stamp to receipt, the pallets' discoveries
        # during start-up included
        "sighting_to_route_p50_s": p(sighting, "p50"),
        "sighting_to_route_p99_s": p(sighting, "p99"),
        "sighting_to_route_max_s": p(sighting, "max"),
        "sighting_to_route_count": p(sighting, "count") or 0,
        "plan_tick_p50_s": p(plan, "p50"),
        "plan_tick_p99_s": p(plan, "p99"),
        "plan_ticks": p(plan, "count") or 0,
        "plan_batch_p50": p(batch, "p50"),
        "plan_batch_mean": p(batch, "mean"),
        "plan_batch_max": p(batch, "max"),
        "plan_per_problem_s": per_problem(p(plan, "p50"), p(batch, "mean")),
        # the tick's fast stage alone (`tiered`'s exact shortest paths, before its separation checks
        # and the refinement within its own budget)
        "plan_fast_per_problem_s": per_problem(p(m.get("plan_fast_s"), "p50"), p(batch, "mean")),
        # the routes robots get at once (a new goal's, a blocked route's detour), before a tick refines
        # them: the quick planner's mean time a call over its mean problems a call
        "quick_per_problem_s": per_problem(p(quick, "mean"), p(quick_batch, "mean")),
        "quick_calls": p(quick, "count") or 0,
        "rejected_total": m.get("rejected_total"),
        "deadlock_resolutions": m.get("deadlock_resolutions"),
    }


def per_problem(tick_s: float | None, batch_mean: float | None) -> float | None:
    """The planning time per problem in the live fleet: a tick's (or call's) time over its mean batch."""
    return tick_s / batch_mean if tick_s is not None and batch_mean else None


def one_line(row: dict[str, Any]) -> str:
    def f(v: Any, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    return (
        f"{row['scenario']} N={row['robots']} {row['planner']}: {row['tasks']} tasks, "
        f"{f(row['tasks_per_robot_hour'], '.1f')} /robot-h, free-flow x{f(row['free_flow_ratio'], '.2f')}, "
        f"min gap {f(row['min_gap_m'], '.3f')} m, near misses {row['near_misses']}, collisions "
        f"{row['collisions']}, deadlocks {row['deadlocks']} (longest {row['longest_deadlock_s']:.0f} s), "
        f"goal->route p99 {f(row['goal_to_route_p99_s'], '.3f')} s, lateral {f(row['max_lateral_dev_m'], '.3f')} m"
    )


def control_loops(log_dir: Path) -> dict[str, dict[str, float] | None]:
    """Each robot process's control-loop summary (`loop_summary`), by its log's name: how late the
    simulated robots ticked on this host."""
    return {p.stem: loop_summary(p.read_text(errors="replace")) for p in sorted(log_dir.glob("robot-*.log"))}


__all__ = ["control_loops", "edge_stats", "one_line", "per_problem"]
