"""What a process costs the machine, from /proc (Linux): CPU seconds, resident memory, and the same over a
process and its descendants (the edge and its planner worker), plus the count of control-loop overruns a
robot process logged. Used by `edgefleet bench fleet` and `edgefleet measure`, which report them beside
their latencies: on a machine whose cores the whole fleet shares, a slow run is explained by its load.

A process that is gone reads as 0 (CPU, memory) and is left out of a tree.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

_CLK_TCK = 100  # os.sysconf("SC_CLK_TCK") on Linux
_OVERRUN_RE = re.compile(r"control loop overran its ([\d.]+) ms period \((\d+) times so far")
_SUMMARY_RE = re.compile(r"control loop: (\d+) rounds, ([\d.]+) ms CPU per robot tick, (\d+) overruns")


def cpu_s(pid: int) -> float:
    """utime + stime of `pid` in seconds (0.0 when it is gone)."""
    seconds = _cpu_s_or_none(pid)
    return 0.0 if seconds is None else seconds


def _cpu_s_or_none(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # fields 14 and 15 of stat(5)


def rss_bytes(pid: int, field: str = "VmRSS") -> int:
    """VmRSS (or VmHWM, the peak) of `pid` in bytes (0 when it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def process_tree(pid: int) -> list[int]:
    """`pid` and its descendants, from /proc."""
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue  # gone meanwhile
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += [c for c, pp in parent.items() if pp == p]
    return out


def tree_cpu_s(pid: int) -> dict[int, float]:
    """`cpu_s` of `pid` and of each of its descendants that is still there (a gone one is left out, so a
    reading after it ended never counts its CPU as negative)."""
    readings = {p: _cpu_s_or_none(p) for p in process_tree(pid)}
    return {p: c for p, c in readings.items() if c is not None}


def tree_cpu_delta_s(before: dict[int, float], after: dict[int, float]) -> float:
    """CPU seconds a tree spent between two `tree_cpu_s` readings. A process that appeared in between
    counts from 0; one that ended in between is not counted after its last reading."""
    return sum(c - before.get(p, 0.0) for p, c in after.items())


def tree_rss_bytes(pid: int, field: str = "VmRSS") -> int:
    """`rss_bytes` summed over `pid` and its descendants."""
    return sum(rss_bytes(p, field) for p in process_tree(pid))


@dataclass(frozen=True)
class LoopSummary:
    """A robot process's control loop over its life, from the summary line its log ends with."""

    rounds: int
    tick_cpu_ms: float  # CPU time of one robot's tick: the same work costs more on a slower machine
    overruns: int


def loop_summary(robot_log: str) -> LoopSummary | None:
    """The closing summary of a robot process's log (its last), None if it has none (it was killed)."""
    summaries = _SUMMARY_RE.findall(robot_log)
    if not summaries:
        return None
    rounds, tick_cpu_ms, overruns = summaries[-1]
    return LoopSummary(int(rounds), float(tick_cpu_ms), int(overruns))


def loop_overruns(robot_log: str) -> int:
    """How many control rounds overran their period over a robot process's life, from its log: the count
    of its closing summary, or, if it has none, the last count its warnings gave (they come at most every
    10 s, so that one may be short)."""
    summary = loop_summary(robot_log)
    if summary is not None:
        return summary.overruns
    return max((int(m.group(2)) for m in _OVERRUN_RE.finditer(robot_log)), default=0)
