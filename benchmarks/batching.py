"""`edgefleet bench batching`: `sa` on the same problems one by one and in batches, interleaved.

The batching row of `edgefleet bench plan` times each configuration once, one after the other; on a shared
machine a load spike in one of them moves the ratio. This benchmark alternates the configurations for
`--repeats` rounds (one by one, then every batch size, then again) and reports each one's best round, so
every ratio compares two timings taken minutes apart at most, under the same conditions. The problems are
`edgefleet bench plan`'s batching problems (every k-th `even-1` scenario of warehouse-10-20-10-2-2), torch
runs on one thread as on the edge (`edgefleet edge --planner-threads 1`), and every configuration plans
with the same seeds (`seed` = the index of a batch's first problem, as in `bench plan`).

Writes `batching.json` and `batching.md` to `--out`.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

import torch

from benchmarks.plan import BATCH_MAP, load_problems, solve

log = logging.getLogger(__name__)


def run(args: argparse.Namespace) -> int:
    torch.manual_seed(0)
    torch.set_num_threads(1)
    if not (args.maps_dir / "movingai").is_dir():
        log.error("no MovingAI maps under %s (give --maps-dir)", args.maps_dir)
        return 2
    bp = load_problems(args.maps_dir, BATCH_MAP)
    n = args.problems
    step = max(1, len(bp.problems) // n)
    problems = bp.problems[::step][:n]
    sizes = [1, *[s for s in args.batch_sizes if s > 1]]
    solve("sa", bp.world, problems[: min(8, n)], batch=8)  # warm-up: imports, caches
    walls: dict[int, list[float]] = {s: [] for s in sizes}
    lengths: dict[int, float] = {}
    for r in range(args.repeats):
        for size in sizes:
            if not args.quiet:
                sys.stderr.write(f"\r  round {r + 1}/{args.repeats}: batch size {size:<4d}")
                sys.stderr.flush()
            results, wall = solve("sa", bp.world, problems, batch=size)
            walls[size].append(wall)
            lengths[size] = sum(x.length_m for x in results if x.ok)
    if not args.quiet:
        sys.stderr.write("\n")
    one = min(walls[1])
    rows = [
        {
            "batch_size": size,
            "best_wall_s": min(walls[size]),
            "walls_s": walls[size],
            "problems_per_s": len(problems) / min(walls[size]),
            "speedup_vs_one_by_one": one / min(walls[size]),
            "total_length_m": lengths[size],
        }
        for size in sizes
    ]
    command = (
        f"edgefleet bench batching --problems {n} --repeats {args.repeats} "
        f"--batch-sizes {','.join(map(str, args.batch_sizes))}"
    )
    report: dict[str, Any] = {"command": command, "map": BATCH_MAP, "problems": len(problems), "rows": rows}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "batching.json").write_text(json.dumps(report, indent=2) + "\n")
    text = markdown(report)
    (args.out / "batching.md").write_text(text)
    print(text)
    return 0


def markdown(report: dict[str, Any]) -> str:
    lines = [
        "# `sa` batching, interleaved",
        "",
        f"`{report['command']}`: {report['problems']} problems of {report['map']}, every configuration "
        "run once per round, rounds alternating; best round of each (torch on one thread).",
        "",
        "| batch size | best wall (s) | problems/s | speed-up vs one by one | rounds (s) |",
        "|---:|---:|---:|---:|---|",
    ]
    for row in report["rows"]:
        rounds = ", ".join(f"{w:.2f}" for w in row["walls_s"])
        lines.append(
            f"| {row['batch_size']} | {row['best_wall_s']:.2f} | {row['problems_per_s']:.1f} | "
            f"{row['speedup_vs_one_by_one']:.2f}× | {rounds} |"
        )
    lines += [
        "",
        "Batch size 1 is the one-by-one run; `total_length_m` in batching.json sums the paths of each "
        "configuration (the planner's result depends on its batch's seed).",
        "",
    ]
    return "\n".join(lines)


__all__ = ["markdown", "run"]
