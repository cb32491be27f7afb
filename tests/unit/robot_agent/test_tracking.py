"""The path tracker and the offline simulation: the method's tracking claims under perturbations."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from edgefleet.cli import main
from robot_agent.control.tracking import PathTracker, TrackerConfig
from robot_agent.kinematics import DiffDriveRobot, Perturbation
from robot_agent.paths import ReferencePath, s_curve, straight
from robot_agent.pilot import densify
from robot_agent.sim import SimConfig, metrics, run_once, summarize

# the reference perturbations
PERTURBED = SimConfig(
    speed_mps=0.5,
    rate_hz=20.0,
    initial_offset_m=0.20,
    perturbation=Perturbation(noise_v_mps=0.05, noise_w_radps=0.1, slip_radps=0.3, slip_tau_s=1.0),
)


def test_off_track_switches_to_recovery_and_back() -> None:
    tracker = PathTracker(straight(10.0))
    assert tracker.step(1.0, 0.30, 0.0).mode == "recovering"  # 30 cm off: beyond ±100 mm
    # back once within 90 % of the 10° and 25 % of the 100 mm
    assert tracker.step(1.0, 0.095, 0.0).mode == "recovering"
    assert tracker.step(1.0, 0.03, 0.0).mode == "recovering"
    assert tracker.step(1.0, 0.02, math.radians(9.5)).mode == "recovering"
    assert tracker.step(1.0, 0.02, math.radians(8.5)).mode == "tracking"
    assert tracker.step(1.0, 0.095, 0.0).mode == "tracking"  # hysteresis: stays until beyond ±100 mm
    assert tracker.step(1.0, 0.02, math.radians(15)).mode == "recovering"  # beyond ±10°


def test_tracker_turns_back_towards_the_path() -> None:
    tracker = PathTracker(straight(10.0))
    tracker.step(1.0, 0.0, 0.0)
    left = tracker.step(1.0, 0.04, 0.0)
    right = tracker.step(1.0, -0.04, 0.0)
    assert left.mode == right.mode == "tracking"
    assert left.w_radps < 0 < right.w_radps
    assert left.wheel_diff_mps < 0 < right.wheel_diff_mps


def test_arrives_at_the_end() -> None:
    tracker = PathTracker(straight(1.0))
    cmd = tracker.step(0.98, 0.0, 0.0)
    assert cmd.mode == "arrived" and cmd.v_mps == 0.0


def test_bends_are_tracked_against_the_heading_the_feed_forward_turns_through() -> None:
    """A route's 31° and 45° bends, noise-free at 20 Hz: against the polyline's heading, which jumps at
    each vertex while the feed-forward turns across it, the fuzzy controller fights the turn, the robot
    overshoots past the vertex and leaves tracking at the 45° one; against the smoothed heading it stays
    on the bends within 1.5 cm."""
    route = [(0.0, 0.0), (2.0, 0.0), (3.0, 0.6), (5.0, 0.6), (6.0, -0.4), (9.0, -0.4)]
    path = ReferencePath(densify(route, 0.1)[0])
    worst, modes = {}, {}
    for smooth in (False, True):
        robot = DiffDriveRobot(x=0.0, y=0.0, theta=0.0)
        tracker = PathTracker(path, config=TrackerConfig(smooth_bends=smooth))
        lat, seen = [], set()
        for _ in range(600):
            cmd = tracker.step(*robot.pose)
            if cmd.mode == "arrived":
                break
            seen.add(cmd.mode)
            lat.append(abs(cmd.projection.lateral_dev_m))
            robot.step(cmd.v_mps, cmd.w_radps, 0.05)
        assert cmd.mode == "arrived"
        worst[smooth], modes[smooth] = max(lat), seen
    assert worst[True] < 0.015 < 0.02 < worst[False], worst
    assert modes[True] == {"tracking"} and "recovering" in modes[False], modes


def test_noise_free_tracking_is_tight() -> None:
    on_path = SimConfig(initial_offset_m=0.0)
    m = metrics(run_once(s_curve(), on_path, seed=0), on_path, seed=0)
    assert m.arrived and m.settle_time_s == 0.0
    assert m.max_lateral_dev_m < 0.005  # curvature feed-forward: the S costs millimetres
    offset = SimConfig(initial_offset_m=0.2)
    m = metrics(run_once(s_curve(), offset, seed=0), offset, seed=0)
    assert m.arrived and 0.0 < m.settle_time_s < 10.0
    assert m.max_lateral_dev_m <= offset.settle_band_m + 1e-3  # no overshoot beyond the band


@pytest.mark.parametrize("make_path", [straight, s_curve], ids=["straight", "s-curve"])
def test_method_claim_within_5_cm_over_10_seeds(make_path: object) -> None:
    path = make_path()  # type: ignore[operator]
    per_seed = [metrics(run_once(path, PERTURBED, seed=s), PERTURBED, seed=s) for s in range(10)]
    summary = summarize(per_seed)
    assert summary["all_arrived"]
    assert summary["max_lateral_dev_m"] <= 0.05, summary
    assert summary["settle_time_s"] < 10.0
    assert summary["collisions"] == 0


def test_same_seed_same_trace_other_seed_other_trace() -> None:
    a = run_once(s_curve(), PERTURBED, seed=3)
    b = run_once(s_curve(), PERTURBED, seed=3)
    c = run_once(s_curve(), PERTURBED, seed=4)
    assert (a.x_m == b.x_m).all()
    assert len(a.x_m) != len(c.x_m) or (a.x_m != c.x_m).any()


def test_sim_cli_contract(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.json"
    png = tmp_path / "m.png"
    argv = "sim --path s-curve --speed 0.5 --rate 20 --noise-v 0.05 --noise-w 0.1 --slip 0.3 --slip-tau 1.0"
    rc = main([*argv.split(), "--seeds", "2", "--json", str(out), "--plot", str(png)])
    assert rc == 0
    data = json.loads(out.read_text())
    for key in (
        "max_lateral_dev_m",
        "rms_lateral_dev_m",
        "max_heading_dev_rad",
        "settle_time_s",
        "decision_time_us",
    ):
        assert isinstance(data[key], float) and math.isfinite(data[key]), key
    assert len(data["seeds"]) == 2
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "max lateral deviation" in capsys.readouterr().out


def test_sim_cli_rejects_bad_arguments(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    assert main(["sim", "--speed", "-1"]) == 2
    assert "--speed must be a positive number" in caplog.text
    bad = tmp_path / "bad.txt"
    bad.write_text("0,0\nzz\n")
    assert main(["sim", "--path", str(bad)]) == 2
    assert f"{bad}:2:" in caplog.text


def test_the_pilots_blocked_test_agrees_with_checking_every_hit() -> None:
    """Pilot.blocked_until looks only at the hits near the path ahead: the arc length it returns is the
    one of measuring every sample against every hit."""
    from robot_agent.pilot import Pilot

    pilot = Pilot()
    pilot.set_path([(0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (9.0, 3.5)])
    assert pilot.path is not None
    cfg, rng = pilot.config, np.random.default_rng(5)
    found = 0
    for _ in range(400):
        s_m = float(rng.uniform(0.0, pilot.path.length_m))
        hits = rng.uniform([-1.0, -2.0], [10.0, 5.0], size=(int(rng.integers(0, 60)), 2))
        s_end = min(s_m + cfg.lookahead_m, pilot.path.length_m)
        samples = np.arange(s_m, s_end + 1e-9, cfg.sample_step_m)
        pts = pilot.path.points_at(samples)
        d2 = ((pts[:, None, :] - hits[None, :, :]) ** 2).sum(axis=2) if len(hits) else np.zeros((len(pts), 0))
        near = np.flatnonzero((d2 < cfg.path_clearance_m**2).any(axis=1)) if len(hits) else []
        expected = float(samples[near[-1]]) if len(near) else None
        assert pilot.blocked_until(s_m, hits) == expected
        found += expected is not None
    assert 50 < found < 350  # both answers were exercised


def test_the_speed_into_a_sharp_bend_leaves_the_wheels_room_for_corrections() -> None:
    route = [(0.0, 0.0), (3.0, 0.0), (3.0, -3.0)]  # a 90° vertex at 3 m
    path = ReferencePath(densify(route, 0.1)[0])
    kappa = path.curvature_ahead(0.3)
    assert kappa[0] == 0.0 and kappa.max() == pytest.approx(0.5 * (math.pi / 2) / 0.1, rel=1e-6)
    tracker = PathTracker(path)
    cfg, params = tracker.config, tracker.params
    straight_on = tracker.step(1.0, 0.0, 0.0)
    assert straight_on.mode == "tracking" and straight_on.v_mps == pytest.approx(cfg.speed_mps)
    near = tracker.step(2.85, 0.0, 0.0)  # within 0.3 m of the vertex's segments
    cap = cfg.bend_wheel_share * params.max_speed_mps / (1 + kappa.max() * params.axle_length_m / 2)
    assert near.v_mps == pytest.approx(cap, rel=1e-6) and cap < 0.7 * cfg.speed_mps
    # the windowed maximum against its definition, on a route with short and long segments
    odd = ReferencePath(densify([(0.0, 0.0), (2.0, 0.0), (2.05, 0.4), (3.0, 0.5), (3.0, 3.0)], 0.1)[0])
    k, s = np.abs(odd._seg_curv), odd.s
    for look in (0.0, 0.3, 1.0):
        ends = np.searchsorted(s[:-1], s[1:] + look, side="left")
        want = [k[i : max(i + 1, int(e))].max() for i, e in enumerate(ends)]
        np.testing.assert_array_equal(odd.curvature_ahead(look), want)
    uncapped = PathTracker(path, config=TrackerConfig(bend_wheel_share=0.0))
    uncapped.step(1.0, 0.0, 0.0)
    assert uncapped.step(2.85, 0.0, 0.0).v_mps == pytest.approx(cfg.speed_mps)
