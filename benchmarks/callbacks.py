"""`edgefleet bench callbacks`: how long a Zenoh sample takes from `put` to a Python subscriber callback
while the receiving process's main thread computes (issue 5: is the GIL part of the route-delivery tail?).

A receiver process declares `--subscribers` callback subscribers (one of them on the published key) and
keeps its main thread busy `--busy` of the time in pure Python; a sender process, connected to it over
TCP on 127.0.0.1, puts a stamped sample every 20 ms. The receiver's callback takes the receipt time, and
both run on this host, so receipt − stamp is the one-way latency. Each configuration varies the callback
threading (`zenoh.handlers.Callback(indirect=...)`: a Python thread per subscriber, or the Zenoh network
thread) and the interpreter's GIL switch interval. Prints a table and optionally writes JSON.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import struct
import subprocess
import sys
import time
from typing import Any

import numpy as np

from edgefleet.procs import free_port

log = logging.getLogger(__name__)

PERIOD_S = 0.02
_WORK_SLICE_S = 0.003


def _config(mode: str, endpoint: str) -> Any:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5(mode + "/endpoints", json.dumps([endpoint]))
    return conf


def _receive(
    endpoint: str, indirect: bool, subscribers: int, switch_s: float, busy: float, secs: float
) -> None:
    import zenoh

    sys.setswitchinterval(switch_s)
    latencies: list[int] = []

    def on_sample(sample: Any) -> None:
        latencies.append(time.time_ns() - struct.unpack("<q", sample.payload.to_bytes())[0])

    with zenoh.open(_config("listen", endpoint)) as session:
        subs = [
            session.declare_subscriber(f"bench/cb/{k}", zenoh.handlers.Callback(on_sample, indirect=indirect))
            for k in range(subscribers)
        ]
        print("ready", flush=True)
        idle_s = _WORK_SLICE_S * (1.0 - busy) / busy
        end = time.monotonic() + secs
        x = 0
        while time.monotonic() < end:  # the main thread: pure-Python work `busy` of the time
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < _WORK_SLICE_S:
                x += sum(i * i for i in range(50))
            time.sleep(idle_s)
        log.debug("%d subscribers undeclared with the session", len(subs))
    print(json.dumps(latencies[5:]), flush=True)  # the first few include the connection's start


def _send(endpoint: str, count: int) -> None:
    import zenoh

    with zenoh.open(_config("connect", endpoint)) as session:
        pub = session.declare_publisher("bench/cb/0")
        time.sleep(1.0)  # the receiver's subscriptions have reached this session
        for _ in range(count):
            pub.put(struct.pack("<q", time.time_ns()))
            time.sleep(PERIOD_S)


def _one(indirect: bool, switch_s: float, args: argparse.Namespace) -> dict[str, Any]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    me = [sys.executable, "-m", "benchmarks.callbacks"]
    receive = [endpoint, str(int(indirect)), str(args.subscribers), str(switch_s), str(args.busy)]
    receiver = subprocess.Popen(
        [*me, "receive", *receive, str(args.duration + 3.0)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert receiver.stdout is not None
        if receiver.stdout.readline().strip() != "ready":
            raise RuntimeError("the receiver did not start")
        subprocess.run([*me, "send", endpoint, str(int(args.duration / PERIOD_S))], check=True, timeout=120)
        out, _ = receiver.communicate(timeout=60)
    finally:
        if receiver.poll() is None:
            receiver.kill()
            receiver.wait(timeout=10)
    ms = np.asarray(json.loads(out.strip().splitlines()[-1]), dtype=np.float64) / 1e6
    return {
        "indirect": indirect,
        "switch_interval_ms": switch_s * 1e3,
        "samples": int(ms.size),
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
    }


def run(args: argparse.Namespace) -> int:
    rows = [_one(ind, sw, args) for ind, sw in itertools.product((True, False), (0.005, 0.001))]
    print(
        f"{args.subscribers} callback subscribers, main thread busy {args.busy:.0%}, one put per "
        f"{PERIOD_S * 1e3:.0f} ms for {args.duration:g} s"
    )
    print("| callback thread | GIL switch interval | samples | p50 ms | p99 ms | max ms |")
    print("|---|---|---:|---:|---:|---:|")
    for r in rows:
        thread = "own Python thread (indirect)" if r["indirect"] else "Zenoh network thread"
        print(
            f"| {thread} | {r['switch_interval_ms']:g} ms | {r['samples']} | {r['p50_ms']:.2f} | "
            f"{r['p99_ms']:.2f} | {r['max_ms']:.2f} |"
        )
    if args.json is not None:
        args.json.write_text(
            json.dumps({"config": vars(args) | {"json": str(args.json)}, "rows": rows}, indent=1)
        )
    return 0


if __name__ == "__main__":  # the receiver and sender processes of `_one`
    role, rest = sys.argv[1], sys.argv[2:]
    if role == "receive":
        _receive(rest[0], rest[1] == "1", int(rest[2]), float(rest[3]), float(rest[4]), float(rest[5]))
    else:
        _send(rest[0], int(rest[1]))
