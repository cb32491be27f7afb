"""The edge's metrics snapshot with 50 robots' pose-age windows full (2048 samples each), as the loop
takes it every second: the median of 20 snapshots, in ms. Run from a checkout:
`python docs/measurements/metrics_snapshot.py`."""

import statistics
import time

import numpy as np

from edge_server.metrics import EdgeMetrics

metrics = EdgeMetrics()
rng = np.random.default_rng(0)
for _ in range(2100):
    for r in range(50):
        metrics.on_pose_age(f"r{r}", int(rng.exponential(5e6)))
times = []
for _ in range(20):
    t0 = time.perf_counter()
    metrics.snapshot(time.time_ns())
    times.append(time.perf_counter() - t0)
print(f"snapshot with 50 robots' windows full: {1e3 * statistics.median(times):.2f} ms (median of 20)")
