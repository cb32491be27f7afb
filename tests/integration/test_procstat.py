"""shared/procstat: CPU and memory from /proc, over a process tree, and a robot process's loop summary."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time

from shared.procstat import (
    LoopSummary,
    cpu_s,
    loop_overruns,
    loop_summary,
    process_tree,
    rss_bytes,
    tree_cpu_delta_s,
    tree_cpu_s,
)

_W = "2026-12-20 15:13:%02d,601 WARNING robot_agent.fleet: "
LOG = (
    _W % 14
    + "control loop overran its 50 ms period (1 times so far; this round took 52.4 ms for 10 robots)\n"
    + _W % 58
    + "control loop overran its 50 ms period (20 times so far; this round took 58.1 ms for 10 robots)\n"
    + "2026-12-20 15:16:15,683 INFO robot_agent.fleet: "
    + "control loop: 3655 rounds, 1.290 ms CPU per robot tick, 76 overruns\n"
)


def test_loop_summary_and_overruns_from_a_robot_log() -> None:
    assert loop_summary(LOG) == LoopSummary(rounds=3655, tick_cpu_ms=1.29, overruns=76)
    assert loop_overruns(LOG) == 76  # the summary's count, not the last warning's
    killed = LOG.rsplit("\n", 2)[0]  # no summary: the last warning's count
    assert loop_summary(killed) is None and loop_overruns(killed) == 20
    assert loop_overruns("") == 0


def test_cpu_and_memory_of_a_process_tree() -> None:
    # a child that burns CPU, and its own child that sleeps: both are in the tree
    code = (
        "import subprocess, sys, time\n"
        "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)'])\n"
        "print(p.pid, flush=True)\n"
        "t = time.process_time()\n"
        "while time.process_time() - t < 0.5: pass\n"
        "time.sleep(30)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    grandchild = 0
    try:
        assert proc.stdout is not None
        grandchild = int(proc.stdout.readline())
        before = {proc.pid: 0.0}
        deadline = time.monotonic() + 20
        while cpu_s(proc.pid) < 0.45 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert set(process_tree(proc.pid)) == {proc.pid, grandchild}
        readings = tree_cpu_s(proc.pid)
        assert readings[proc.pid] >= 0.45
        assert 0.45 <= tree_cpu_delta_s(before, readings) < 5.0
        assert rss_bytes(proc.pid) > 1 << 20 and rss_bytes(proc.pid, "VmHWM") >= rss_bytes(proc.pid)
    finally:
        proc.kill()
        proc.wait(timeout=10)
        assert proc.stdout is not None
        proc.stdout.close()
        if grandchild:
            with contextlib.suppress(ProcessLookupError):
                os.kill(grandchild, signal.SIGKILL)
    assert rss_bytes(2**22 + 12345) == 0 and cpu_s(2**22 + 12345) == 0.0


def test_a_process_that_ended_in_the_window_never_counts_negative() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        before = tree_cpu_s(proc.pid)
        assert proc.pid in before
    finally:
        proc.kill()
        proc.wait(timeout=10)
    after = tree_cpu_s(proc.pid)  # gone (reaped): left out of the tree's readings
    assert after == {} and tree_cpu_delta_s(before, after) == 0.0
