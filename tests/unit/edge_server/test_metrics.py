"""The edge's traffic and latency metrics (edge_server.metrics)."""

from __future__ import annotations

import json
import logging

import msgpack
import numpy as np
import pytest

from edge_server.metric_stats import Histogram, SampleWindow, counts_between, sorted_percentile
from edge_server.metrics import EdgeMetrics
from shared.messages import Pose, Status

S_NS = 1_000_000_000
MS_NS = 1_000_000


def test_rates_over_the_sliding_window_per_robot_and_key() -> None:
    m = EdgeMetrics(window_s=2.0, bucket_s=0.1)
    for k in range(200):  # 10 s: r1 poses at 20 Hz of 100 B, r2 status at 5 Hz of 40 B
        t = k * 50 * MS_NS
        m.on_message("r1", "pose", 100, t)
        if k % 4 == 0:
            m.on_message("r2", "status", 40, t)
    snap = m.snapshot(10 * S_NS)
    pose = snap["robots"]["r1"]["traffic"]["pose"]
    assert pose["messages"] == 200 and pose["bytes"] == 20_000
    assert pose["messages_per_s"] == pytest.approx(20, rel=0.1)
    assert pose["bytes_per_s"] == pytest.approx(2000, rel=0.1)
    status = snap["robots"]["r2"]["traffic"]["status"]
    assert status["messages_per_s"] == pytest.approx(5, rel=0.15)
    assert snap["keys"]["pose"]["messages"] == 200
    assert snap["total"]["messages"] == 250 and snap["total"]["bytes"] == 20_000 + 50 * 40
    # Silence: the window empties, the totals stay.
    later = m.snapshot(20 * S_NS)["robots"]["r1"]["traffic"]["pose"]
    assert later["messages_per_s"] == 0 and later["messages"] == 200


def test_rate_before_a_full_window_divides_by_the_time_seen() -> None:
    m = EdgeMetrics(window_s=10.0, bucket_s=0.1)
    for k in range(11):  # 10 Hz for 1 s
        m.on_message("r1", "pose", 10, k * 100 * MS_NS)
    rate = m.snapshot(S_NS)["robots"]["r1"]["traffic"]["pose"]["messages_per_s"]
    assert rate == pytest.approx(11, rel=0.01)


def test_pose_age_percentiles_per_robot_and_overall() -> None:
    m = EdgeMetrics()
    for k in range(1, 101):
        pose = Pose(robot_id="r1", seq=k, stamp_ns=k * S_NS, x_m=0, y_m=0, heading_rad=0)
        m.on_pose(pose, received_ns=k * S_NS + k * MS_NS)  # ages 1..100 ms
    m.on_pose_age("r2", 500 * MS_NS)
    snap = m.snapshot(0)
    r1 = snap["robots"]["r1"]["pose_age_s"]
    assert r1["count"] == 100
    assert r1["p50"] == pytest.approx(0.0505, abs=1e-4)
    assert r1["p90"] == pytest.approx(0.0901, abs=1e-4)
    assert r1["p99"] == pytest.approx(0.09901, abs=1e-4)
    assert r1["max"] == pytest.approx(0.1)
    assert snap["robots"]["r2"]["pose_age_s"]["p50"] == pytest.approx(0.5)
    assert snap["robots"]["r2"]["traffic"] == {}
    assert snap["pose_age_s"]["count"] == 101


def test_sample_windows_are_bounded() -> None:
    w = SampleWindow(max_samples=10)
    for k in range(100):
        w.add(k)
    stats = w.stats()
    assert len(w) == 10 and stats["count"] == 100 and stats["window"] == 10
    assert stats["max"] == 99 and stats["p50"] == pytest.approx(94.5)
    empty = SampleWindow().stats()
    assert empty["p50"] is None and empty["count"] == 0


def test_window_percentiles_are_numpys_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    for k in range(2000):
        x = rng.exponential(0.01, int(rng.integers(1, 300))) * 10.0 ** int(rng.integers(-3, 3))
        if k % 3 == 0:
            x = np.round(x, 3)  # ties
        if k % 5 == 0:
            x = -x
        xs = np.sort(x)
        for p in (0, 1, 50, 90, 99, 99.9, 100):
            assert sorted_percentile(xs, p) == float(np.percentile(x, p))
    w = SampleWindow(max_samples=64)
    samples = rng.normal(0.02, 0.01, 100)
    for v in samples:
        w.add(v)
    stats, kept = w.stats(), samples[-64:]
    assert [stats["p50"], stats["p90"], stats["p99"]] == np.percentile(kept, (50, 90, 99)).tolist()
    assert stats["max"] == kept.max() and stats["mean"] == kept.mean()


def test_the_pose_age_histogram_keeps_every_pose_and_gives_any_intervals_percentiles() -> None:
    m = EdgeMetrics(max_samples=10)  # the sample windows forget; the histogram does not
    for k in range(1, 101):
        m.on_pose_age("r1", k * MS_NS)  # ages 1..100 ms
    before = m.snapshot(0)["pose_age_hist"]
    for k in range(1, 1001):
        m.on_pose_age("r1", 200 * MS_NS + k * MS_NS // 10)  # 200.1..300 ms
    after = m.snapshot(0)["pose_age_hist"]
    bin_s = after["bin_s"]
    assert bin_s == 0.0005
    everything = after["counts"]
    assert sum(n for _, n in everything) == 1100

    def near(value: float | None, sample_s: float) -> bool:  # the upper edge of the sample's bin
        return value is not None and sample_s - 1e-12 <= value <= sample_s + bin_s + 1e-12

    # p99 of all 1100: the 1089th smallest, 200 + 989 · 0.1 = 298.9 ms
    assert near(Histogram.percentile_of(everything, 99, bin_s), 0.2989)
    assert near(Histogram.percentile_of(everything, 50, bin_s), 0.245)  # the 550th
    window = counts_between(before["counts"], everything)
    assert sum(n for _, n in window) == 1000
    assert near(Histogram.percentile_of(window, 0, bin_s), 0.2001)  # the smallest of the window
    assert near(Histogram.percentile_of(window, 100, bin_s), 0.3)
    assert near(Histogram.percentile_of(window, 50, bin_s), 0.25)
    assert Histogram.percentile_of([], 99, bin_s) is None


def test_histogram_bins_clamp_at_both_ends() -> None:
    h = Histogram(bin_s=0.001, max_s=1.0)
    for v in (-0.5, 0.0, 0.0015, 5.0, float("inf"), float("nan")):
        h.add(v)
    assert h.counts() == [[0, 2], [1, 1], [1000, 3]]
    with pytest.raises(ValueError):
        Histogram(bin_s=0.0)


def test_plan_time_and_sighting_to_route_latency_from_both_ends() -> None:
    m = EdgeMetrics()
    m.on_plan(3, 0.02)
    m.on_plan(1, 0.04, fast_s=0.01)
    m.on_quick(4, 0.008)
    status = Status(
        robot_id="r1", seq=1, stamp_ns=0, mode="tracking", route_seq=4, route_latency_ns=80 * MS_NS
    )
    m.on_status(status)
    m.on_status(status)  # statuses repeat the last route's latency: it counts once
    m.on_sighting_to_route("r1", 120 * MS_NS, route_seq=5)
    m.on_sighting_to_route("r1", -1)  # no route yet
    m.on_sighting_to_route("r2", 10 * MS_NS)  # without a route seq: every call counts
    m.on_sighting_to_route("r2", 10 * MS_NS)
    m.on_cause_to_publish("r1", 30 * MS_NS)
    snap = m.snapshot(2 * S_NS)
    assert snap["plan_time_s"]["count"] == 2 and snap["plan_time_s"]["max"] == pytest.approx(0.04)
    assert snap["plan_batch"]["mean"] == pytest.approx(2)
    assert snap["plan_fast_s"]["count"] == 1 and snap["plan_fast_s"]["max"] == pytest.approx(0.01)
    assert snap["quick_time_s"]["count"] == 1 and snap["quick_batch"]["mean"] == pytest.approx(4)
    robot = snap["sighting_to_route_s"]["robot"]
    assert robot["count"] == 4 and robot["max"] == pytest.approx(0.12)
    edge = snap["sighting_to_route_s"]["edge"]
    assert edge["count"] == 1 and edge["p50"] == pytest.approx(0.03)
    assert snap["goal_to_route_s"]["robot"]["count"] == snap["goal_to_route_s"]["edge"]["count"] == 0


def test_goal_to_route_latency_is_kept_apart_from_sighting_to_route() -> None:
    m = EdgeMetrics()
    m.on_goal_to_route("r1", 200 * MS_NS)
    m.on_goal_to_route("r1", 100 * MS_NS)
    m.on_goal_to_route("r1", -1)  # no route yet
    m.on_goal_to_publish("r1", 40 * MS_NS)
    m.on_sighting_to_route("r2", 10 * MS_NS)
    m.on_cause_to_publish("r2", 5 * MS_NS)
    snap = m.snapshot(S_NS)
    robot, edge = snap["goal_to_route_s"]["robot"], snap["goal_to_route_s"]["edge"]
    assert robot["count"] == 2 and robot["max"] == pytest.approx(0.2) and robot["p50"] == pytest.approx(0.15)
    assert edge["count"] == 1 and edge["p50"] == pytest.approx(0.04)
    sighting = snap["sighting_to_route_s"]
    assert sighting["robot"]["count"] == 1 and sighting["robot"]["max"] == pytest.approx(0.01)
    assert sighting["edge"]["count"] == 1 and sighting["edge"]["max"] == pytest.approx(0.005)
    assert "goal_to_route_ms p99=199.0" in m.log_summary(S_NS)  # between 100 and 200 ms


def test_sent_payloads_are_counted_per_robot_and_key() -> None:
    m = EdgeMetrics()
    m.on_message("r1", "pose", 100, 0)
    m.on_sent("r1", "route", 300, 0)
    snap = m.snapshot(S_NS)
    assert snap["robots"]["r1"]["traffic"]["route"]["bytes"] == 300
    assert snap["keys"]["route"]["messages"] == 1 and snap["total"]["bytes"] == 400


def test_rejects_are_counted_by_kind_and_reason_and_logged_once_per_cause(
    caplog: pytest.LogCaptureFixture,
) -> None:
    m = EdgeMetrics()
    with caplog.at_level(logging.WARNING, logger="edge_server.metrics"):
        for _ in range(5):
            m.on_reject("pose", "not_finite", detail="$.x_m")
        m.on_reject("pose", "schema")
        m.on_reject("sightings", "not_finite")
    assert len(caplog.records) == 3
    assert "not_finite" in caplog.records[0].getMessage() and "$.x_m" in caplog.records[0].getMessage()
    snap = m.snapshot(0)
    assert snap["rejected"] == {"pose": {"not_finite": 5, "schema": 1}, "sightings": {"not_finite": 1}}
    assert snap["rejected_total"] == 7


def test_snapshot_is_plain_json_and_msgpack() -> None:
    m = EdgeMetrics()
    m.on_message("r1", "pose", 64, 0)
    m.on_pose_age("r1", MS_NS)
    m.on_reject("goal", "schema")
    snap = m.snapshot(S_NS)
    assert json.loads(json.dumps(snap)) == snap
    assert msgpack.unpackb(msgpack.packb(snap), strict_map_key=True) == snap
    assert set(snap) == {
        "stamp_ns",
        "window_s",
        "robots",
        "keys",
        "total",
        "pose_age_s",
        "pose_age_hist",
        "plan_time_s",
        "plan_batch",
        "plan_fast_s",
        "quick_time_s",
        "quick_batch",
        "sighting_to_route_s",
        "goal_to_route_s",
        "rejected",
        "rejected_total",
        "deadlock_resolutions",
    }
    assert snap["deadlock_resolutions"] == {"detour": 0, "yield": 0, "released": 0}


def test_log_summary_logs_one_line(caplog: pytest.LogCaptureFixture) -> None:
    m = EdgeMetrics()
    m.on_message("r1", "pose", 64, S_NS)
    with caplog.at_level(logging.INFO, logger="edge_server.metrics"):
        line = m.log_summary()
    assert len(caplog.records) == 1 and "\n" not in caplog.records[0].getMessage()
    assert "robots=1" in line and "rejected=0" in line
    assert "sighting_to_route_ms p50=- p99=-" in line and "goal_to_route_ms p99=-" in line


def test_bad_window_is_rejected() -> None:
    with pytest.raises(ValueError):
        EdgeMetrics(window_s=1.0, bucket_s=2.0)


def test_a_window_gives_its_samples_oldest_first_before_and_after_it_wraps() -> None:
    w = SampleWindow(max_samples=4)
    for v in (1.0, 2.0, 3.0):
        w.add(v)
    assert w.samples().tolist() == [1.0, 2.0, 3.0]
    for v in (4.0, 5.0, 6.0):
        w.add(v)
    assert w.samples().tolist() == [3.0, 4.0, 5.0, 6.0] and len(w) == 4
    w.samples()[0] = -1.0  # a copy: the window is not changed through it
    assert w.stats()["p50"] == 4.5
    with pytest.raises(ValueError, match="at least 1"):
        SampleWindow(0)
