"""What the robot processes of `edgefleet bench fleet` logged: each robot's count of the poses it
published (its closing line), the control loop's rounds and run time, and from those the rates."""

from __future__ import annotations

import re
import time

TICKS_RE = re.compile(r"stopping (\d+) robot\(s\) after (\d+) ticks")
PUBLISHED_RE = re.compile(r" ([A-Za-z0-9_-]+): published (\d+) poses$", re.M)
LOOP_RE = re.compile(r"control loop: (\d+) rounds, ([0-9.]+) ms CPU per robot tick, (\d+) overruns")


def published_counts(robot_logs: list[str], ids: list[str]) -> dict[str, int]:
    """Each robot's count of the poses it published, from its process's closing log lines; ValueError
    naming the robots of `ids` that logged none (a process that did not stop cleanly): without it their
    loss cannot be counted."""
    counts = {rid: int(n) for text in robot_logs for rid, n in PUBLISHED_RE.findall(text)}
    missing = [rid for rid in ids if rid not in counts]
    if missing:
        shown = ", ".join(missing[:5]) + (", ..." if len(missing) > 5 else "")
        raise ValueError(f"{len(missing)} robot(s) logged no pose count as they stopped ({shown})")
    return {rid: counts[rid] for rid in ids}


def tick_rate_hz(robot_log: str) -> float | None:
    """Control-loop rounds per second of one robot process, from its log."""
    ticks = TICKS_RE.search(robot_log)
    run_s = robot_run_s(robot_log) if ticks is not None else None
    return int(ticks.group(2)) / run_s if ticks is not None and run_s else None


def pose_rate_hz(robot_log: str) -> float | None:
    """Poses per second of the robot of one process that published the fewest, from its log."""
    counts = [int(n) for _, n in PUBLISHED_RE.findall(robot_log)]
    run_s = robot_run_s(robot_log) if counts else None
    return min(counts) / run_s if counts and run_s else None


def loop_summary(robot_log: str) -> dict[str, float] | None:
    """The control loop's closing summary in one robot process's log: {"rounds", "cpu_ms_per_tick",
    "overruns"} (rounds that ended after their period), or None when it logged none (it did not stop
    cleanly, or had no robot)."""
    m = LOOP_RE.findall(robot_log)
    if not m:
        return None
    rounds, cpu_ms, overruns = m[-1]
    return {"rounds": int(rounds), "cpu_ms_per_tick": float(cpu_ms), "overruns": int(overruns)}


def robot_run_s(text: str) -> float | None:
    """Seconds the robot process's control loop ran: from its 'control loop: N robot(s) at' line (before
    that line existed: its last 'started at' line, the last agent made) to its 'stopping' line."""
    stamp = r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d{3}) "
    starts = re.findall(stamp + r".*control loop: \d+ robot\(s\) at", text, re.M) or re.findall(
        stamp + r".*started at", text, re.M
    )
    stops = re.findall(stamp + r".*stopping \d+ robot", text, re.M)
    if not starts or not stops:
        return None

    def seconds(m: tuple[str, str]) -> float:
        return time.mktime(time.strptime(m[0], "%Y-%m-%d %H:%M:%S")) + int(m[1]) / 1e3

    return seconds(stops[-1]) - seconds(starts[-1])


__all__ = [
    "LOOP_RE",
    "PUBLISHED_RE",
    "TICKS_RE",
    "loop_summary",
    "pose_rate_hz",
    "published_counts",
    "robot_run_s",
    "tick_rate_hz",
]
