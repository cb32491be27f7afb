"""throughput.md, throughput.json and the plots of `edgefleet bench throughput` (benchmarks.throughput):
one table row per run, the A/B of the planners at each scenario and fleet size (the same sweep, the same
host), the definitions, and two plots: throughput against N, and where the robots' time went."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from benchmarks.throughput_watch import SHARES

COLUMNS = [
    ("scenario", "scenario", "{}"),
    ("robots", "N", "{:d}"),
    ("coordination", "coordination", "{}"),
    ("tasks", "tasks", "{:d}"),
    ("tasks_per_robot_hour", "tasks/robot-h", "{:.1f}"),
    ("free_flow_ratio", "time ÷ free-flow p50", "{:.2f}"),
    ("free_flow_ratio_p90", "p90", "{:.2f}"),
    ("min_gap_m", "min gap m", "{:.3f}"),
    ("p1_gap_m", "p1 gap m", "{:.3f}"),
    ("near_misses", "near misses", "{:d}"),
    ("collisions", "collisions", "{:d}"),
    ("deadlocks", "deadlocks", "{:d}"),
    ("longest_deadlock_s", "longest s", "{:.0f}"),
    ("goal_to_route_p99_s", "goal→route p99 s", "{:.3f}"),
    ("sighting_to_route_p99_s", "sighting→route p99 s", "{:.3f}"),
    ("sighting_to_route_count", "sightings timed", "{:d}"),
    ("plan_per_problem_s", "plan s/problem", "{:.3f}"),
    ("quick_per_problem_s", "first route s/problem", "{:.4f}"),
    ("plan_tick_p50_s", "plan tick p50 s", "{:.2f}"),
    ("plan_tick_p99_s", "p99 s", "{:.2f}"),
    ("plan_batch_mean", "batch mean", "{:.1f}"),
    ("plan_batch_max", "batch max", "{:.0f}"),
    ("max_lateral_dev_m", "lateral dev m", "{:.3f}"),
]


def _cell(value: Any, fmt: str) -> str:
    return "-" if value is None else fmt.format(value)


def label(row: dict[str, Any]) -> str:
    """How a run coordinated its robots: its planner, and whether the edge resolved deadlocks."""
    return str(row.get("coordination") or row["planner"])


def table(rows: list[dict[str, Any]]) -> list[str]:
    head = "| " + " | ".join(title for _, title, _ in COLUMNS) + " |"
    rule = "|" + "|".join("---" if fmt == "{}" else "---:" for _, _, fmt in COLUMNS) + "|"
    body = ["| " + " | ".join(_cell(r.get(k), f) for k, _, f in COLUMNS) + " |" for r in rows]
    return [head, rule, *body]


def shares_table(rows: list[dict[str, Any]]) -> list[str]:
    lines = [
        "| scenario | N | coordination | " + " | ".join(SHARES) + " |",
        "|---|---:|---|" + "---:|" * len(SHARES),
    ]
    for r in rows:
        shares = r.get("time_shares") or {}
        cells = [_cell(shares.get(k), "{:.0%}") for k in SHARES]
        lines.append(f"| {r['scenario']} | {r['robots']} | {label(r)} | " + " | ".join(cells) + " |")
    return lines


def ab_lines(rows: list[dict[str, Any]]) -> list[str]:
    """Per scenario and fleet size, each coordination's throughput against the first one's."""
    planners = list(dict.fromkeys(label(r) for r in rows))
    if len(planners) < 2:
        return ["(one coordination in this sweep: no A/B)"]
    base = planners[0]
    lines = [
        "| scenario | N | "
        + " | ".join(f"{p} tasks/robot-h" for p in planners)
        + " | "
        + " | ".join(f"{p} ÷ {base}" for p in planners[1:])
        + " |",
        "|---|---:|" + "---:|" * (2 * len(planners) - 1),
    ]
    groups = dict.fromkeys((r["scenario"], r["robots"]) for r in rows)
    for scenario, n in groups:
        by = {label(r): r for r in rows if r["scenario"] == scenario and r["robots"] == n}
        tph = [by.get(p, {}).get("tasks_per_robot_hour") for p in planners]
        b = tph[0]
        ratios = [None if (t is None or not b) else t / b for t in tph[1:]]
        lines.append(
            f"| {scenario} | {n} | "
            + " | ".join(_cell(t, "{:.1f}") for t in tph)
            + " | "
            + " | ".join(_cell(x, "{:.2f}") for x in ratios)
            + " |"
        )
    return lines


def plan_time_lines(rows: list[dict[str, Any]], reference: str = "visibility") -> list[str]:
    """Per scenario and fleet size, each coordination's planning time per problem (the whole tick's, its
    fast stage's, and the first route's from the quick planner) over the `reference` planner's tick in
    the same sweep."""
    refs = {(r["scenario"], r["robots"]): r.get("plan_per_problem_s") for r in rows if label(r) == reference}
    if not refs:
        return [f"(no {reference} run in this sweep: no ratio)"]
    cols = [
        ("plan_per_problem_s", "tick"),
        ("plan_fast_per_problem_s", "fast stage"),
        ("quick_per_problem_s", "first route"),
    ]
    lines = [
        "| scenario | N | coordination | "
        + " | ".join(f"{name} s/problem | ÷ {reference}" for _, name in cols)
        + " |",
        "|---|---:|---|" + "---:|---:|" * len(cols),
    ]
    for r in rows:
        ref = refs.get((r["scenario"], r["robots"]))
        cells = []
        for key, _ in cols:
            v = r.get(key)
            cells += [_cell(v, "{:.4f}"), _cell(v / ref if v is not None and ref else None, "{:.2f}")]
        lines.append(f"| {r['scenario']} | {r['robots']} | {label(r)} | " + " | ".join(cells) + " |")
    return lines


def markdown(doc: dict[str, Any]) -> str:
    cfg, rows = doc["config"], doc["runs"]
    return "\n".join(
        [
            "# Throughput at density",
            "",
            f"`{cfg['command']}` on {cfg['host']}. Written by the command; "
            "the discussion of what the figures mean is in [throughput-notes.md](throughput-notes.md).",
            "",
            "Each run: a router, the edge with its task generator (every robot alternates pick-ups and "
            "drop-offs), and N robots in robot processes on 127.0.0.1, in real time, measured from the "
            "robots' true poses and statuses after every robot is seen.",
            "",
            "## Runs",
            "",
            *table(rows),
            "",
            "![throughput against N](throughput.png)",
            "",
            "## Coordination A/B (same sweep, same host)",
            "",
            *ab_lines(rows),
            "",
            "## Planning time per problem against the exact visibility planner (same sweep)",
            "",
            *plan_time_lines(rows),
            "",
            "## Where the robots' time went",
            "",
            *shares_table(rows),
            "",
            "![time shares](throughput-shares.png)",
            "",
            "## Definitions",
            "",
            "- **gap**: distance between two robots' discs (centres less both radii), every robot's latest "
            "pose carried forward to the sample's instant; *min* and *p1* over the closest gap of each "
            "sample (10 Hz).",
            f"- **near miss**: a pair entering a gap under the safety distance ({cfg['safety_m']:g} m), "
            "counted again only after it cleared it by 5 cm; **collision**: the same under 0.",
            f"- **deadlock**: a robot with an unreached goal that stays within "
            f"{cfg['deadlock']['progress_m']:g} m of where it was {cfg['deadlock']['window_s']:g} s ago; its "
            "length runs from then until it moves that far or its goal changes.",
            f"- **free-flow time**: the exact shortest path (`visibility`, inflated by the robot's radius) "
            f"from where the task began to its goal at {cfg['cruise_speed_mps']:g} m/s, plus its turns at "
            f"{cfg['turn_rate_radps']:g} rad/s; the ratio is the task's time over it.",
            "- **time shares**: moving (tracking, recovering, approaching), holding, avoiding, waiting for "
            "a route (idle, arrived), from each robot's mode.",
            "- **goal→route**: a goal's stamp to the first route for it arriving at the observer, which "
            "hears the routes through the same router as the robots; only goals issued after the "
            "measurement began count. **sighting→route**: the stamp of the sighting whose map change "
            "blocked a route to the robot's receipt of the new route, as the robots report it to the edge "
            "(whole run; only the edge tells such a route from a replan it made on a pose); **sightings "
            "timed**: how many. **plan tick**, **batch**: the edge's planning ticks and the robots "
            "planned in each; **plan s/problem**: the tick's p50 time over its mean batch; **fast stage**: "
            "the same of the tick's fast stage (`tiered`'s exact shortest paths, before its separation "
            "checks and its refinement); **first route "
            "s/problem**: the quick planner's (the route a new goal or a blocked route gets at once, in "
            "the edge's loop, before a tick refines it) mean time a call over its mean problems a call.",
            "- **coordination**: the edge's planner; *no resolution* when the edge left robots blocked "
            "by others to the planner (`edge --no-deadlock-resolution`), else it gave them a detour or "
            "made one yield (edge_server.deadlock).",
            "",
        ]
    )


def plot(doc: dict[str, Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = doc["runs"]
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    planners = list(dict.fromkeys(label(r) for r in rows))
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5 * len(scenarios), 3.6), squeeze=False)
    for ax, scenario in zip(axes[0], scenarios, strict=True):
        for planner in planners:
            pts = sorted(
                (r["robots"], r["tasks_per_robot_hour"] or 0.0)
                for r in rows
                if r["scenario"] == scenario and label(r) == planner
            )
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=planner)
        ax.set(title=scenario, xlabel="robots", ylabel="tasks per robot-hour")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "throughput.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 0.35 * len(rows) + 1.2))
    labels = [f"{r['scenario']} N={r['robots']} {label(r)}" for r in rows]
    left = [0.0] * len(rows)
    for share in SHARES:
        vals = [((r.get("time_shares") or {}).get(share) or 0.0) for r in rows]
        ax.barh(labels, vals, left=left, label=share)
        left = [a + b for a, b in zip(left, vals, strict=True)]
    ax.set(xlabel="share of robot-time", xlim=(0, 1))
    ax.invert_yaxis()
    ax.legend(ncols=len(SHARES), loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(out / "throughput-shares.png", dpi=110)
    plt.close(fig)


def write_report(doc: dict[str, Any], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "throughput.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "throughput.md").write_text(markdown(doc))
    plot(doc, out)


__all__ = ["markdown", "plot", "write_report"]
