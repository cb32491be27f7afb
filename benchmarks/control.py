"""`edgefleet bench control`: the fuzzy controller's decision time against scikit-fuzzy, and their agreement.

Everything is measured in one run on one machine: scikit-fuzzy's `compute()` per decision, the tabulated
fast form for one decision and batched over 100 robots, the exact vectorised form batched, and the
largest difference from scikit-fuzzy over random inputs.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import logging
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import skfuzzy

from robot_agent.control.fuzzy import (
    FastFuzzyController,
    FuzzyConfig,
    agreement,
    build_skfuzzy_controller,
    skfuzzy_decide,
)

log = logging.getLogger(__name__)

BATCH_ROBOTS = 100
SINGLE_BLOCK_CALLS = 2000  # scalar decisions per timing block
TARGETS = {"speedup_single": 100.0, "speedup_batch100": 1000.0, "max_diff_frac": 1e-3}


def _median_block_us(block: Callable[[], None], *, repeats: int, decisions_per_block: int) -> float:
    """Median over `repeats` timed blocks of the time per decision, in µs (after one warm-up block)."""
    block()
    times_ns = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        block()
        times_ns.append(time.perf_counter_ns() - t0)
    return statistics.median(times_ns) / decisions_per_block / 1e3


def _machine() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scikit_fuzzy": skfuzzy.__version__,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
    }


def measure(
    cfg: FuzzyConfig,
    *,
    n_agreement: int = 10_000,
    repeats: int = 7,
    skfuzzy_calls: int = 200,
    seed: int = 0,
    progress: bool = True,
) -> dict[str, Any]:
    """The benchmark's figures (times in µs per decision) and the machine they were measured on."""
    rng = np.random.default_rng(seed)
    fast = FastFuzzyController(cfg)

    def inputs(n: int) -> tuple[np.ndarray, np.ndarray]:
        return (
            rng.uniform(-cfg.angle_range_rad, cfg.angle_range_rad, n),
            rng.uniform(-cfg.centre_range_m, cfg.centre_range_m, n),
        )

    skfuzzy_us, scalar_diff = _time_skfuzzy(cfg, fast, *inputs(skfuzzy_calls))
    fast_us_single = _time_single(fast, *inputs(SINGLE_BLOCK_CALLS), repeats=repeats)
    fast_us_batch100, exact_us_batch100 = _time_batches(fast, *inputs(BATCH_ROBOTS), repeats=repeats)
    agree = agreement(cfg, n=n_agreement, seed=seed, progress=progress)
    results: dict[str, Any] = {
        "skfuzzy_us": skfuzzy_us,
        "fast_us_single": fast_us_single,
        "fast_us_batch100": fast_us_batch100,
        "exact_us_batch100": exact_us_batch100,
        "speedup_single": skfuzzy_us / fast_us_single,
        "speedup_batch100": skfuzzy_us / fast_us_batch100,
        "speedup_exact_batch100": skfuzzy_us / exact_us_batch100,
        "max_diff_frac": agree["max_diff_frac"],
        "max_diff_frac_exact": agree["max_diff_frac_exact"],
        "mean_diff_frac": agree["mean_diff_frac"],
        "max_diff_frac_scalar_compute": float(scalar_diff.max()) / cfg.output_range_mps,
        "n_agreement": n_agreement,
        "n_agreement_total": agree["n_total"],
        "skfuzzy_calls": skfuzzy_calls,
        "repeats": repeats,
        "seed": seed,
        "config": dataclasses.asdict(cfg),
        "machine": _machine(),
        "measured_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    results["targets"] = TARGETS
    results["targets_met"] = {
        "speedup_single": results["speedup_single"] >= TARGETS["speedup_single"],
        "speedup_batch100": results["speedup_batch100"] >= TARGETS["speedup_batch100"],
        "max_diff_frac": results["max_diff_frac"] <= TARGETS["max_diff_frac"],
    }
    return results


def _time_skfuzzy(
    cfg: FuzzyConfig, fast: FastFuzzyController, angle: np.ndarray, centre: np.ndarray
) -> tuple[float, np.ndarray]:
    """scikit-fuzzy, one compute() per decision on distinct inputs (its cache never hits): the median µs
    per decision, and the fast form's |difference| from each of those decisions."""
    sim = build_skfuzzy_controller(cfg)
    skfuzzy_decide(sim, cfg, 0.0, 0.0)  # warm-up
    skf_ns, skf_out = [], []
    for a, d in zip(angle.tolist(), centre.tolist(), strict=True):
        t0 = time.perf_counter_ns()
        skf_out.append(skfuzzy_decide(sim, cfg, a, d))
        skf_ns.append(time.perf_counter_ns() - t0)
    return statistics.median(skf_ns) / 1e3, np.abs(fast.decide_batch(angle, centre) - np.array(skf_out))


def _time_single(fast: FastFuzzyController, angle: np.ndarray, centre: np.ndarray, *, repeats: int) -> float:
    """The fast form, one decision at a time (the loop's own overhead is included), µs per decision."""
    pairs = list(zip(angle.tolist(), centre.tolist(), strict=True))
    decide = fast.decide

    def single_block() -> None:
        for a, d in pairs:
            decide(a, d)

    return _median_block_us(single_block, repeats=repeats, decisions_per_block=len(pairs))


def _time_batches(
    fast: FastFuzzyController, angle: np.ndarray, centre: np.ndarray, *, repeats: int
) -> tuple[float, float]:
    """The tabulated and the exact form batched over `BATCH_ROBOTS` robots (`angle`, `centre`): per
    decision = batch time / robots, µs."""
    calls = 200

    def batch_block() -> None:
        for _ in range(calls):
            fast.decide_batch(angle, centre)

    def exact_block() -> None:
        for _ in range(calls // 10):
            fast.decide_exact_batch(angle, centre)

    fast_us = _median_block_us(batch_block, repeats=repeats, decisions_per_block=calls * BATCH_ROBOTS)
    exact_us = _median_block_us(exact_block, repeats=repeats, decisions_per_block=calls // 10 * BATCH_ROBOTS)
    return fast_us, exact_us


def format_table(r: dict[str, Any]) -> str:
    """The printed report of `measure`'s results."""
    m = r["machine"]
    lines = [
        "fuzzy controller, time per decision (median)",
        f"  {'form':<40} {'us/decision':>12} {'vs scikit-fuzzy':>16}",
        f"  {'scikit-fuzzy compute()':<40} {r['skfuzzy_us']:12.2f} {'1x':>16}",
        f"  {'fast (tabulated), single decision':<40} {r['fast_us_single']:12.3f} "
        f"{r['speedup_single']:15,.0f}x   target >= {TARGETS['speedup_single']:,.0f}x",
        f"  {'fast (tabulated), batch of 100 robots':<40} {r['fast_us_batch100']:12.3f} "
        f"{r['speedup_batch100']:15,.0f}x   target >= {TARGETS['speedup_batch100']:,.0f}x",
        f"  {'exact vectorised, batch of 100 robots':<40} {r['exact_us_batch100']:12.3f} "
        f"{r['speedup_exact_batch100']:15,.0f}x",
        f"agreement with scikit-fuzzy over {r['n_agreement_total']:,} inputs "
        f"({r['n_agreement']:,} random + edges, zero, beyond the universe), max |difference| / output range:",
        f"  tabulated {100 * r['max_diff_frac']:.4f} %   exact {100 * r['max_diff_frac_exact']:.2e} %   "
        f"(target <= {100 * TARGETS['max_diff_frac']:.1f} %); tabulated vs the timed scalar compute() calls "
        f"{100 * r['max_diff_frac_scalar_compute']:.4f} %",
        f"machine: {m['platform']}, {m['cpu_count']} CPUs, python {m['python']}, numpy {m['numpy']}, "
        f"scikit-fuzzy {m['scikit_fuzzy']}",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Measure, print the table, write the JSON; exit status 1 when the agreement target is missed."""
    results = measure(
        FuzzyConfig(),
        n_agreement=args.n_agreement,
        repeats=args.repeats,
        skfuzzy_calls=args.skfuzzy_calls,
        seed=args.seed,
        progress=sys.stderr.isatty(),
    )
    print(format_table(results))
    if args.json is not None:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(results, indent=2) + "\n")
        log.info("wrote %s", path)
    return 0 if results["targets_met"]["max_diff_frac"] else 1
