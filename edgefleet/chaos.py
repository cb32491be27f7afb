"""`edgefleet chaos`: run one fault scenario against a real fleet and report what it cost, as JSON.

It starts a Zenoh router on a free port, the edge server (and a standby edge where the scenario needs
one), every robot in its own process behind its own link emulator (shared.linkemu), and an observer
session (FleetMonitor + chaos_truth.GroundTruth): the rig, edgefleet.chaos_rig. Once every robot drives
its first route and the fleet has settled it injects the fault (edgefleet.chaos_scenarios), waits for
recovery, keeps watching for the rest of `--duration`, then freezes the robots (SIGSTOP) so that every
sighting in flight lands, compares what the robots published with what the edge integrated
(edgefleet.chaos_sightings), and stops everything. hostile-peer
kills nothing: a hostile client session attacks the fleet instead (edgefleet.hostile), and a fleet process
that exits is one of its findings (`crashed`) rather than the end of the run.

Exit 0 when the scenario ran (its findings are in the JSON), 2 on bad arguments, 3 when the scenario needs
a feature this build lacks (the JSON says which, under "error"), 1 when the fleet could not be run.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from edgefleet.chaos_hostile import HostilePeerAttack
from edgefleet.chaos_rig import DEFAULT_SCENARIO, ChaosRig, ChaosSettings, edge_flags
from edgefleet.chaos_scenarios import BASIC_FAULTS, Fault, FaultWindow
from edgefleet.chaos_sightings import compare_sightings
from shared.flags import add_fleet_flag, add_scenario_flag, load_scenario_arg
from shared.host import interrupt_on_signals
from shared.maps.scenario import load_scenario
from shared.transport import init_logging

log = logging.getLogger(__name__)

_ALL: tuple[type[Fault], ...] = (*BASIC_FAULTS, HostilePeerAttack)
FAULTS: dict[str, type[Fault]] = {f.name: f for f in _ALL}
"""Every scenario, by name."""
SCENARIOS = tuple(FAULTS)
EXIT_UNAVAILABLE = 3


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, choices=SCENARIOS, help="the fault to inject")
    p.add_argument("--robots", type=int, default=4, help="robots, one process and link each (default 4)")
    p.add_argument("--json", type=Path, required=True, metavar="FILE", help="write the findings here")
    p.add_argument(
        "--duration",
        "--duration-s",
        dest="duration_s",
        type=float,
        default=None,
        help="seconds the fleet runs once ready, the fault included (longer if recovery takes longer; "
        "default 30, hostile-peer 90)",
    )
    p.add_argument("--seed", type=int, default=0)
    add_scenario_flag(p, flag="--scenario-file", default=DEFAULT_SCENARIO, help="map scenario TOML")
    add_fleet_flag(p, default="chaos")
    p.add_argument("--settle-s", type=float, default=4.0, help="driving before the fault (default 4)")
    p.add_argument("--fault-s", type=float, default=5.0, help="freeze and link-cut length (default 5)")
    p.add_argument("--link-lease-s", type=float, default=2.0, help="robots' Zenoh link lease (default 2)")
    p.add_argument("--route-lease-s", type=float, default=3.0, help="the edge's route lease (default 3)")
    p.add_argument("--recovery-timeout-s", type=float, default=30.0)
    p.add_argument("--startup-timeout-s", type=float, default=120.0)
    p.add_argument("--log-dir", type=Path, default=None, help="process logs (default: a temporary folder)")


# ---- one run ----------------------------------------------------------------------------------------


def run_chaos(settings: ChaosSettings) -> dict[str, Any]:
    """Run `settings.scenario`; returns the findings (module docstring). Raises nothing the fleet does:
    a run that could not happen has "error" set. Every process and emulator is stopped before it returns."""
    fault = FAULTS[settings.scenario]()
    result: dict[str, Any] = {
        "scenario": fault.name,
        "robots": settings.robots,
        "recovery_s": None,
        "recovered": False,
        "collisions": None,
        "lease_overruns": None,
        "sightings_lost": None,
        "recovery_definition": fault.recovery,
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(settings).items()},
        "log_dir": str(settings.log_dir),
    }
    if fault.needs_standby and "--standby" not in edge_flags():
        result["error"] = "unavailable: `edgefleet edge --standby` does not exist in this build"
        result["unavailable"] = True
        return result
    scenario = load_scenario(settings.scenario_file)
    if settings.robots > len(scenario.robots):
        result["error"] = (
            f"--robots {settings.robots}: the scenario defines {len(scenario.robots)} start poses, and every "
            "robot runs in its own process, which can only take its start from the scenario"
        )
        return result
    rig = ChaosRig(settings, scenario)
    t_start = time.time_ns()
    try:
        _run(rig, fault, result, t_start)
    except (RuntimeError, OSError, TimeoutError) as err:
        result["error"] = str(err)
        log.error("%s", err)
    finally:
        result["exit_codes"] = rig.close()
    return result


def _run(rig: ChaosRig, fault: Fault, result: dict[str, Any], t_start: int) -> None:
    s = rig.settings
    t_ready = _start_fleet(rig, fault, t_start)
    rig.sleep(s.settle_s)

    window = fault.inject(rig)
    healthy_at: dict[str, int] = {}

    def recovered() -> bool:
        now = time.time_ns()
        for rid in window.robots:
            if rid not in healthy_at and rig.truth.healthy(
                rid, since_ns=window.end_ns, min_term=window.min_term
            ):
                healthy_at[rid] = now
        return len(healthy_at) == len(window.robots)

    ok = rig.wait(recovered, s.recovery_timeout_s)
    t_recovered = time.time_ns() if ok else None
    result.update(details := {"fault": window.details})
    details["fault"].update(fault.after(rig, window))
    end = max(t_ready + int(s.duration_s * 1e9), (t_recovered or 0) + 2_000_000_000)
    rig.sleep(max(0.0, (end - time.time_ns()) / 1e9))
    result.update(fault.finish(rig, window))

    sightings = compare_sightings(rig, fault)
    times = _Times(start=t_start, ready=t_ready, recovered=t_recovered)
    result.update(_findings(rig, window, healthy_at, times), **sightings)
    result["problems"] = problems = fault.problems(result, s)
    result["ok"] = not problems


def _start_fleet(rig: ChaosRig, fault: Fault, t_start: int) -> int:
    """Router, edge, observer, the fault's own extras, the robots; when every robot drove a route
    (wall ns). Raises RuntimeError if the edge or a robot does not get that far in time."""
    s = rig.settings
    rig.tolerate_exits = fault.tolerates_exits
    rig.start_router()
    rig.start_edge("edge", edge_id="edge-1")
    rig.connect_observer()
    # robots start once the edge serves: it must hear every sighting from the first one
    if not rig.wait(lambda: rig.metrics() is not None, s.startup_timeout_s):
        raise RuntimeError(f"the edge did not serve metrics within {s.startup_timeout_s:.0f} s")
    fault.prepare(rig)
    rig.start_robots()
    truth = rig.truth
    if not rig.wait(
        lambda: all(truth.healthy(r, since_ns=t_start, min_term=None) for r in rig.robot_ids),
        s.startup_timeout_s,
    ):
        raise RuntimeError(f"not every robot drove a route within {s.startup_timeout_s:.0f} s")
    return time.time_ns()


@dataclass(frozen=True)
class _Times:
    """The run's milestones, wall ns: its start, every robot driving, every robot recovered (None: not)."""

    start: int
    ready: int
    recovered: int | None


def _findings(rig: ChaosRig, window: FaultWindow, healthy_at: dict[str, int], t: _Times) -> dict[str, Any]:
    """The scenario-independent findings: recovery, collisions, separation, lease overruns, timings, and
    what the fleet got done."""
    assert rig.monitor is not None
    truth = rig.truth
    return {
        "recovered": t.recovered is not None,
        "recovery_s": None if t.recovered is None else round((t.recovered - window.end_ns) / 1e9, 3),
        "recovery_per_robot_s": {
            r: round((at - window.end_ns) / 1e9, 3) for r, at in sorted(healthy_at.items())
        },
        "collisions": truth.collisions_robot + truth.collisions_obstacle(),
        "collisions_robot": truth.collisions_robot,
        "collisions_obstacle": truth.collisions_obstacle(),
        "min_robot_separation_m": None
        if math.isinf(truth.min_separation_m)
        else round(truth.min_separation_m, 3),
        "lease_overruns": len(truth.overruns),
        "lease_overrun_events": truth.overruns,
        "timings_s": {
            "startup": round((t.ready - t.start) / 1e9, 3),
            "fault_start": round((window.start_ns - t.ready) / 1e9, 3),
            "fault_end": round((window.end_ns - t.ready) / 1e9, 3),
            "recovered": None if t.recovered is None else round((t.recovered - t.ready) / 1e9, 3),
            "observed": round((time.time_ns() - t.ready) / 1e9, 3),
        },
        "goals_reached": sum(st.goals_reached for st in rig.monitor.status.values()),
        "distance_m": round(sum(st.distance_m for st in rig.monitor.status.values()), 2),
    }


def run(args: argparse.Namespace) -> int:
    if args.duration_s is None:
        args.duration_s = FAULTS[args.scenario].default_duration_s
    problems = [
        name
        for name, v in (
            ("--robots", args.robots >= 1),
            ("--duration", math.isfinite(args.duration_s) and args.duration_s > 0),
            ("--fault-s", math.isfinite(args.fault_s) and args.fault_s > 0),
            ("--link-lease-s", math.isfinite(args.link_lease_s) and args.link_lease_s > 0),
            ("--route-lease-s", math.isfinite(args.route_lease_s) and args.route_lease_s > 0),
        )
        if not v
    ]
    if problems:
        log.error("invalid %s", ", ".join(problems))
        return 2
    if load_scenario_arg(args.scenario_file, log=log) is None:
        return 2
    settings = ChaosSettings(
        scenario=args.scenario,
        robots=args.robots,
        duration_s=args.duration_s,
        seed=args.seed,
        scenario_file=args.scenario_file,
        fleet=args.fleet,
        settle_s=args.settle_s,
        fault_s=args.fault_s,
        link_lease_s=args.link_lease_s,
        route_lease_s=args.route_lease_s,
        recovery_timeout_s=args.recovery_timeout_s,
        startup_timeout_s=args.startup_timeout_s,
        **({"log_dir": args.log_dir} if args.log_dir is not None else {}),
    )
    init_logging()
    with interrupt_on_signals():
        # the emulators' "cannot reach upstream" while the router restarts or stops is expected here
        logging.getLogger("shared.linkemu").setLevel(logging.ERROR)
        result = run_chaos(settings)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2, default=str) + "\n")
    print(format_result(result))
    if result.get("unavailable"):
        return EXIT_UNAVAILABLE
    return 1 if "error" in result else 0


def format_result(r: dict[str, Any]) -> str:
    if "error" in r:
        return f"chaos {r['scenario']}: could not run: {r['error']}"
    verdict = "ok" if r["ok"] else "; ".join(r["problems"])
    if "poisoned_cells" in r:  # hostile-peer
        age = r["genuine_pose_age_p99_s"]
        return (
            f"chaos {r['scenario']}: {r['robots']} robots, {r['attack_messages']} hostile messages, crashed "
            f"{r['crashed_processes']}, poisoned cells {r['poisoned_cells']}, genuine pose age p99 "
            f"{'n/a' if age is None else f'{age:.3f} s'}, rejected {sum(r['rejected_by_reason'].values())}, "
            f"collisions {r['collisions']}, goals {r['goals_reached']} -> {verdict}"
        )
    lost = r["sightings_lost"]
    if lost is None:
        lost = f"n/a (measured {r.get('sightings_lost_measured')})"
    return (
        f"chaos {r['scenario']}: {r['robots']} robots, recovery {r['recovery_s']} s, collisions "
        f"{r['collisions']}, lease overruns {r['lease_overruns']}, sightings lost {lost}"
        f" -> {verdict}"
    )


__all__ = ["SCENARIOS", "ChaosRig", "ChaosSettings", "run_chaos"]
