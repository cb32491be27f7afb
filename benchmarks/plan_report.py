"""planning.md and planning.png of `edgefleet bench plan` (benchmarks.plan), rendered from the report
planning.json holds: optimality on the even-1 scenarios, what annealing adds over `sa`'s initial path, the
method's Table 1 and batching."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np


def render_markdown(report: dict[str, Any], planners: list[str], args: argparse.Namespace) -> str:
    lines = _header(report, args)
    lines += _optimality(report, planners)
    lines += _sa_vs_initial(report)
    lines += _table1(report, planners)
    lines += _batching(report)
    lines.append("")
    return "\n".join(lines)


def _header(report: dict[str, Any], args: argparse.Namespace) -> list[str]:
    return [
        "# Planning benchmark",
        "",
        f"Made by `edgefleet bench plan {' '.join(sys.argv[3:])}` on {report['machine']['platform']}, "
        f"Python {report['machine']['python']}, torch {report['machine']['torch']}. Maps: MovingAI MAPF "
        'benchmarks (Stern et al., SoCS 2019, ODC-By; docs/design.md, "Reference maps"). Radius 0, the grid '
        "geometry of docs/design.md; the optimum is the exact any-angle shortest path (`visibility`).",
        "",
        "## Optimality on the even-1 scenarios",
        "",
        "Success = a collision-free path (validated segment by segment). Ratio = length ÷ exact optimum, over "
        "successes. Time = median per problem (for `sa`, the wall time of its batch of "
        f"{args.batch}, shared by the problems solved together; `per problem` divides the total).",
        "",
    ]


def _optimality(report: dict[str, Any], planners: list[str]) -> list[str]:
    lines = [
        "| map | planner | problems | success | median ratio | p95 ratio | max ratio | median time (s) | per problem (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in report["optimality"].items():
        for planner in ["visibility", *planners]:
            s = row[planner]
            lines.append(
                f"| {name} | {planner} | {s['n']} | {100 * s['success_rate']:.1f} % | {s['median_ratio']:.4f} | "
                f"{s['p95_ratio']:.4f} | {s['max_ratio']:.4f} | {s['median_time_s']:.4f} | {s['time_per_problem_s']:.4f} |"
            )
    lines += [
        "",
        "The scenario files' own `optimal_length` is the 8-connected grid optimum; median octile ÷ any-angle "
        "optimum per map: "
        + ", ".join(f"{k} {v['octile_over_optimum_median']:.3f}" for k, v in report["optimality"].items())
        + ".",
        "",
    ]
    return lines


def _sa_vs_initial(report: dict[str, Any]) -> list[str]:
    lines = [
        "## What annealing adds over its initial path",
        "",
        "| map | initial ÷ optimum (median) | sa ÷ optimum (median) | sa ÷ initial (median) | kept the initial path |",
        "|---|---|---|---|---|",
    ]
    for name, s in report["sa_vs_initial"].items():
        lines.append(
            f"| {name} | {s['initial_over_optimum_median']:.4f} | {s['sa_over_optimum_median']:.4f} | "
            f"{s['sa_over_initial_median']:.4f} | {s['fell_back_to_initial']} |"
        )
    return lines


def _table1(report: dict[str, Any], planners: list[str]) -> list[str]:
    t1 = report["table1"]
    lines = [
        "",
        "## The method's Table 1: path length vs iterations",
        "",
        f"{t1['problems']} problems of {t1['map']} with octile length 96-112 m; exact optimum mean "
        f"{t1['optimum_mean_m']:.1f} m. Mean length of the successful paths (success count). `astar` and "
        "`thetastar` do not iterate: the same at every budget. `apf` iterations are descent steps; `rrtstar` "
        "iterations are OMPL planner iterations.",
        "",
        "| iterations | " + " | ".join(planners) + " |",
        "|---|" + "---|" * len(planners),
    ]
    for iters, cells in t1["rows"].items():
        lines.append(
            f"| {iters} | "
            + " | ".join(f"{cells[p]['mean_length_m']:.1f} m ({cells[p]['success']})" for p in planners)
            + " |"
        )
    return lines


def _batching(report: dict[str, Any]) -> list[str]:
    b = report["batching"]
    lines = [
        "",
        "## Batching",
        "",
        f"`sa` on {b['problems']} problems of {b['map']}, in batches of each size, against the same problems "
        "one by one (batch size 1 is that run again). The default `sa` starts chains from `anyangle` and A* "
        "paths (both searched for a whole batch in one multi-source Dijkstra call); the second configuration "
        "starts from A* paths only. The machine is shared: compare rows of one run only.",
        "",
        "| configuration | batch size | wall (s) | problems/s | speed-up vs one by one |",
        "|---|---|---|---|---|",
    ]
    for label, cfg in b["configs"].items():
        lines.append(
            f"| {label} | one by one | {cfg['one_by_one_s']:.2f} | {b['problems'] / cfg['one_by_one_s']:.2f} | 1.00x |"
        )
        for size, s in cfg["rows"].items():
            lines.append(
                f"| {label} | {size} | {s['wall_s']:.2f} | {s['problems_per_s']:.2f} | {s['speedup_vs_one_by_one']:.2f}x |"
            )
    return lines


def plot(report: dict[str, Any], planners: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    _plot_optimality(axes[0], report, planners)
    _plot_table1(axes[1], report, planners)
    ax = axes[2]
    for label, cfg in report["batching"]["configs"].items():
        sizes = [int(k) for k in cfg["rows"]]
        ax.plot(sizes, [cfg["rows"][str(k)]["speedup_vs_one_by_one"] for k in sizes], "o-", label=label)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("batch size")
    ax.set_ylabel("speed-up vs one by one")
    ax.set_title("sa batching")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_optimality(ax: Any, report: dict[str, Any], planners: list[str]) -> None:
    maps = list(report["optimality"])
    width = 0.8 / max(1, len(planners))
    for k, planner in enumerate(planners):
        vals = [report["optimality"][m][planner]["median_ratio"] for m in maps]
        ax.bar(np.arange(len(maps)) + k * width, vals, width, label=planner)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xticks(
        np.arange(len(maps)) + 0.4 - width / 2, [m.replace("warehouse", "wh") for m in maps], rotation=20
    )
    ax.set_ylim(0.98, None)
    ax.set_ylabel("median length ÷ exact optimum")
    ax.set_title("optimality (even-1, radius 0)")
    ax.legend(fontsize=8)


def _plot_table1(ax: Any, report: dict[str, Any], planners: list[str]) -> None:
    iters = [int(i) for i in report["table1"]["rows"]]
    for planner in planners:
        ax.plot(
            iters,
            [report["table1"]["rows"][str(i)][planner]["mean_length_m"] for i in iters],
            "o-",
            label=planner,
        )
    ax.axhline(report["table1"]["optimum_mean_m"], color="k", ls="--", lw=0.8, label="exact optimum")
    ax.set_xlabel("iterations")
    ax.set_ylabel("mean path length (m)")
    ax.set_title("Table 1: length vs iterations")
    ax.legend(fontsize=8)


__all__ = ["plot", "render_markdown"]
