"""`edgefleet bench plan`: the planners against each other and against the exact optimum.

Four parts, all measured in one run: the method's Table 1 (path length vs iterations on a warehouse map
with ~100 m paths), optimality on the MovingAI `even-1` scenarios (length ÷ the exact any-angle optimum
from `visibility`, success = a collision-free path), batching (problems per second for several batch
sizes vs the same problems one by one), and what annealing adds over `sa`'s own initial path.
Writes docs/benchmarks/planning.json, and planning.md and planning.png from it (benchmarks.plan_report).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from benchmarks.plan_report import plot, render_markdown
from edge_server.planning import PlanBudget, PlanningWorld, PlanProblem, PlanResult, make_planner
from shared.maps import load_movingai_map, load_movingai_scen

log = logging.getLogger(__name__)

MOVINGAI_MAPS = (
    "random-32-32-10",
    "room-32-32-4",
    "warehouse-10-20-10-2-1",
    "warehouse-10-20-10-2-2",
    "warehouse-20-40-10-2-2",
)
TABLE1_MAP = "warehouse-20-40-10-2-2"
BATCH_MAP = "warehouse-10-20-10-2-2"


@dataclass
class Problems:
    name: str
    world: PlanningWorld
    problems: list[PlanProblem]
    octile: list[float]


def load_problems(maps_dir: Path, name: str, *, limit: int | None = None) -> Problems:
    grid = load_movingai_map(maps_dir / "movingai" / f"{name}.map")
    scen = load_movingai_scen(maps_dir / "movingai" / f"{name}-even-1.scen")
    if limit is not None and limit < len(scen):
        # spread over the length buckets rather than the first (shortest) ones
        scen = [scen[i] for i in np.linspace(0, len(scen) - 1, limit).round().astype(int)]
    return Problems(
        name,
        PlanningWorld(grid),
        [PlanProblem(s.start_xy, s.goal_xy) for s in scen],
        [s.optimal_length for s in scen],
    )


def solve(
    planner_name: str,
    world: PlanningWorld,
    problems: Sequence[PlanProblem],
    *,
    batch: int,
    options: dict[str, Any] | None = None,
    **budget: Any,
) -> tuple[list[PlanResult], float]:
    """Results and the total wall time, in batches of `batch` problems per call."""
    planner = make_planner(planner_name, **(options or {}))
    out: list[PlanResult] = []
    t0 = time.perf_counter()
    for lo in range(0, len(problems), batch):
        out += planner.plan(world, problems[lo : lo + batch], budget=PlanBudget(**budget), seed=lo)
    return out, time.perf_counter() - t0


def ratio_stats(results: Sequence[PlanResult], optimum: Sequence[float], wall_s: float) -> dict[str, Any]:
    ok = [r.ok for r in results]
    ratios = np.array([r.length_m / o for r, o in zip(results, optimum, strict=True) if r.ok and o > 0])
    return {
        "n": len(results),
        "success_rate": float(np.mean(ok)) if ok else math.nan,
        "median_ratio": float(np.median(ratios)) if len(ratios) else math.nan,
        "p95_ratio": float(np.percentile(ratios, 95)) if len(ratios) else math.nan,
        "max_ratio": float(np.max(ratios)) if len(ratios) else math.nan,
        "median_time_s": float(np.median([r.time_s for r in results])) if results else math.nan,
        "time_per_problem_s": wall_s / max(1, len(results)),
        "failures": _failures(results),
    }


def _failures(results: Sequence[PlanResult]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in results:
        if not r.ok:
            out[str(r.failure)] = out.get(str(r.failure), 0) + 1
    return out


def run(args: argparse.Namespace) -> int:
    torch.manual_seed(0)
    # the edge server runs its planner on one torch thread (`edge --planner-threads`, default 1); on a
    # shared machine a second OpenMP thread makes every large op wait for a core at its barrier
    torch.set_num_threads(1)
    maps_dir: Path = args.maps_dir
    if not (maps_dir / "movingai").is_dir():
        log.error("no MovingAI maps under %s (give --maps-dir)", maps_dir)
        return 2
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    slow = {p.strip() for p in args.slow_planners.split(",") if p.strip()}
    report: dict[str, Any] = {
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "platform": platform.platform(),
        },
        "args": {k: str(v) for k, v in vars(args).items() if not k.startswith("_")},
    }
    steps = len(MOVINGAI_MAPS) * (len(planners) + 1) + len(args.iterations) + 2
    bar = tqdm(total=steps, desc="bench plan", unit="step")
    report["optimality"], report["sa_vs_initial"] = _optimality(maps_dir, planners, slow, args, bar)
    report["table1"] = _table1(maps_dir, planners, args, bar)
    report["batching"] = _batching(maps_dir, args, bar)
    bar.close()

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "planning.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "planning.md").write_text(render_markdown(report, planners, args))
    plot(report, planners, out / "planning.png")
    print((out / "planning.md").read_text())
    log.info("wrote %s, planning.json and planning.png", out / "planning.md")
    return 0


def _optimality(
    maps_dir: Path, planners: list[str], slow: set[str], args: argparse.Namespace, bar: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Optimality on the even-1 scenarios of every map: each planner's ratio statistics against the
    exact optimum, and for `sa` what annealing added over its initial path."""
    optimality: dict[str, Any] = {}
    sa_initial: dict[str, Any] = {}
    for name in MOVINGAI_MAPS:
        probs = load_problems(maps_dir, name, limit=args.limit)
        bar.set_postfix_str(f"{name}: visibility")
        exact, exact_s = solve("visibility", probs.world, probs.problems, batch=len(probs.problems))
        bar.update()
        optimum = [r.length_m if r.ok else math.nan for r in exact]
        row: dict[str, Any] = {
            "problems": len(probs.problems),
            "visibility": ratio_stats(exact, optimum, exact_s),
            "octile_over_optimum_median": float(np.nanmedian(np.array(probs.octile) / np.array(optimum))),
        }
        for planner in planners:
            bar.set_postfix_str(f"{name}: {planner}")
            idx = list(range(len(probs.problems)))
            if planner in slow and args.slow_sample < len(idx):
                idx = [int(i) for i in np.linspace(0, len(idx) - 1, args.slow_sample).round()]
            sub = [probs.problems[i] for i in idx]
            batch = args.batch if planner == "sa" else 1
            budget = {"time_budget_s": args.rrt_time_s} if planner == "rrtstar" else {}
            results, wall = solve(planner, probs.world, sub, batch=batch, **budget)
            row[planner] = ratio_stats(results, [optimum[i] for i in idx], wall)
            if planner == "sa":
                sa_initial[name] = _sa_over_initial(results, [optimum[i] for i in idx])
            bar.update()
        optimality[name] = row
    return optimality, sa_initial


def _sa_over_initial(results: Sequence[PlanResult], optimum: Sequence[float]) -> dict[str, Any]:
    """`sa`'s initial paths and its annealed ones against the optimum and each other (medians)."""
    init = np.array([r.info.get("initial_length_m", math.nan) for r in results])
    opt = np.array(optimum)
    sa_len = np.array([r.length_m if r.ok else math.nan for r in results])
    sources = [r.info.get("source", "") for r in results]
    return {
        "initial_over_optimum_median": float(np.nanmedian(init / opt)),
        "sa_over_optimum_median": float(np.nanmedian(sa_len / opt)),
        "sa_over_initial_median": float(np.nanmedian(sa_len / init)),
        "fell_back_to_initial": sum(s == "initial" for s in sources),
    }


def _table1(maps_dir: Path, planners: list[str], args: argparse.Namespace, bar: Any) -> dict[str, Any]:
    """The method's Table 1: mean path length per iteration budget on ~100 m problems of TABLE1_MAP."""
    t1 = load_problems(maps_dir, TABLE1_MAP)
    pick = [i for i, o in enumerate(t1.octile) if 96.0 <= o <= 112.0][: args.table1_problems]
    t1_probs = [t1.problems[i] for i in pick]
    t1_exact, _ = solve("visibility", t1.world, t1_probs, batch=len(t1_probs))
    table1: dict[str, Any] = {
        "map": TABLE1_MAP,
        "problems": len(t1_probs),
        "optimum_mean_m": float(np.mean([r.length_m for r in t1_exact if r.ok])),
        "rows": {},
    }
    for iters in args.iterations:
        bar.set_postfix_str(f"table 1: {iters} iterations")
        cells: dict[str, Any] = {}
        for planner in planners:
            # astar and thetastar do not iterate: an iteration budget would only cap their expansions
            limits: dict[str, Any] = {} if planner in ("astar", "thetastar") else {"max_iterations": iters}
            if planner == "rrtstar":
                limits["time_budget_s"] = args.rrt_time_s
            batch = len(t1_probs) if planner == "sa" else 1
            results, _ = solve(planner, t1.world, t1_probs, batch=batch, **limits)
            lengths = [r.length_m for r in results if r.ok]
            cells[planner] = {
                "mean_length_m": float(np.mean(lengths)) if lengths else math.nan,
                "success": f"{len(lengths)}/{len(results)}",
            }
        table1["rows"][str(iters)] = cells
        bar.update()
    return table1


def _batching(maps_dir: Path, args: argparse.Namespace, bar: Any) -> dict[str, Any]:
    """`sa`'s throughput per batch size against the same problems one by one, in two configurations."""
    bp = load_problems(maps_dir, BATCH_MAP)
    n = max(args.batch_sizes)
    step = max(1, len(bp.problems) // n)
    b_probs = bp.problems[::step][:n]
    batching: dict[str, Any] = {"map": BATCH_MAP, "problems": len(b_probs), "configs": {}}
    for label, options in (("sa", {}), ("sa, A* initial paths only", {"initial": ("astar",)})):
        bar.set_postfix_str(f"batching ({label}): one by one")
        _, one_s = solve("sa", bp.world, b_probs, batch=1, options=options)
        rows: dict[str, Any] = {}
        for size in args.batch_sizes:
            bar.set_postfix_str(f"batching ({label}): {size}")
            _, wall = solve("sa", bp.world, b_probs, batch=size, options=options)
            rows[str(size)] = {
                "wall_s": wall,
                "problems_per_s": len(b_probs) / wall,
                "speedup_vs_one_by_one": one_s / wall,
            }
        batching["configs"][label] = {"one_by_one_s": one_s, "rows": rows}
        bar.update()
    return batching
