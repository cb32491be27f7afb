"""`edgefleet measure`'s children: one started with a nice value runs below this process."""

from __future__ import annotations

import os
import time
from pathlib import Path

# --- a short real sweep -------------------------------------------------------------------------------


def test_a_child_started_with_nice_runs_below_this_process(tmp_path: Path) -> None:
    # measure starts the simulated robots so (`--robot-nice`): they yield the shared cores
    from edgefleet.procs import Children, free_port

    children = Children(log_dir=tmp_path)
    try:
        proc = children.start("router", ["router", "--listen", f"tcp/127.0.0.1:{free_port()}"], nice=3)
        want = os.getpriority(os.PRIO_PROCESS, 0) + 3
        deadline = time.monotonic() + 10.0
        while os.getpriority(os.PRIO_PROCESS, proc.pid) != want and time.monotonic() < deadline:
            time.sleep(0.05)  # `nice -n 3` sets it before it runs Python
        assert os.getpriority(os.PRIO_PROCESS, proc.pid) == want
        assert proc.poll() is None
    finally:
        children.stop()
    assert proc.poll() is not None
