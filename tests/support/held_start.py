"""`python -m tests.support.held_start READY MODULE[,MODULE...] -- EDGEFLEET_ARGS...`: a process that
imports the modules (the slow part of a cold start: zenoh, numpy, scikit-fuzzy, ...), creates the file
READY, waits for one line on stdin, and only then runs `edgefleet EDGEFLEET_ARGS`.

End-to-end tests use it (`Fleet.start_robots(held=True)`) where a process must join at a chosen moment:
on a loaded 2-core machine a cold start takes seconds to tens of seconds, a released one well under one.
SIGINT before the release ends it like any other `edgefleet` process.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    if len(argv) < 3 or argv[2] != "--":
        raise SystemExit(
            "usage: python -m tests.support.held_start READY MODULE[,MODULE...] -- EDGEFLEET_ARGS..."
        )
    ready, modules, args = Path(argv[0]), argv[1], argv[3:]
    for name in filter(None, modules.split(",")):
        importlib.import_module(name)
    from edgefleet.cli import main as edgefleet_main

    ready.touch()
    try:
        if not sys.stdin.readline():  # stdin closed without a release: the test gave up on this process
            return 1
    except KeyboardInterrupt:
        return 130
    return edgefleet_main(args)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
