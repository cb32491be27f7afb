"""The seam between a robot's on-board core and its body: what the core reads from the robot (its pose and
odometry, its range scans) and what it writes to it (wheel commands).

The core (`robot_agent.onboard`, or `robot_agent.central_mode` for a robot the edge decides for, with
the brain, pilot, control, behaviours, route, evidence and paths behind them) knows the robot only
through a `Body` and knows the fleet only through its transport (`robot_agent.link`). `SimBody`
(`robot_agent.sim_body`) is the simulated one; a real base plugs in here, such as a ROS 2 base over
rmw_zenoh (odometry and a laser scan in, a velocity command out) or a VDA 5050 vehicle.

Frames and units: SI throughout. Poses are in the map frame of the fleet's scenario: x_m, y_m of the
robot centre in metres, heading_rad counter-clockwise from the map's +x axis. Twists are in the body
frame: v_mps forward along the heading, w_radps counter-clockwise. Scan angles are relative to the
heading, counter-clockwise, from the robot centre.

Timing: the core runs one control tick at its rate (`AgentConfig.rate_hz`, 20 Hz by default) on one
thread, and it never waits: every `Body` method returns at once with what the body has now. Per tick
the core
 1. calls `drive` once or more for the interval since its last tick, the pieces in order, each the
    twist the robot was commanded over it (together at most `MAX_DRIVE_S`, so a stalled loop never
    makes a robot lurch);
 2. reads `pose` and `twist`, which it publishes to the fleet;
 3. calls `see_robots` with the other robots near it, then `scan`;
 4. decides its next twist from that scan (on board), or publishes the scan and takes the edge's
    newest wheel command (central control); that twist is what step 1 drives at the next tick.
A body that moves in real time takes each `drive` as its velocity setpoint from then on (one tick
after the core decided it) and stops by itself when no setpoint comes for a while; the simulated body
moves only inside `drive`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Pose2D = tuple[float, float, float]  # x_m, y_m, heading_rad in the map frame

MAX_DRIVE_S = 0.25  # the most driving time one tick asks of its body


@dataclass(frozen=True, slots=True)
class RangeScan:
    """One planar range scan from the robot centre.

    angles_rel_rad: (K,) beam angles relative to the heading (rad, counter-clockwise).
    ranges_m: (K,) ranges (m) in [0, max_range_m]; a beam that hit nothing reports max_range_m exactly.
    angle_min_rad, angle_step_rad: the layout on the wire (`shared.messages.Scan`): beam k lies at
    angle_min + k·step (to rounding: the core decides on `angles_rel_rad`).
    """

    angles_rel_rad: FloatArray
    ranges_m: FloatArray
    angle_min_rad: float
    angle_step_rad: float
    max_range_m: float


class Body(Protocol):
    """A robot's body as its core sees it: pose and odometry in, range scans in, wheel commands out.

    All methods are called from the core's control thread (see the module docstring for their order
    within a tick) and return at once.
    """

    @property
    def pose(self) -> Pose2D:
        """Where the robot is now: (x_m, y_m, heading_rad) in the map frame. The simulated body gives
        its ground truth; a real one its localisation estimate."""
        ...

    @property
    def twist(self) -> tuple[float, float]:
        """Odometry now: (v_mps, w_radps), the body-frame forward speed and yaw rate."""
        ...

    @property
    def distance_m(self) -> float:
        """Distance driven since the body started (m), reported in the robot's status."""
        ...

    @property
    def collisions(self) -> int:
        """Contacts with obstacles since the body started, each counted once when it begins (the
        simulated body's ground truth; a real one's bumper events), reported in the robot's status."""
        ...

    def drive(self, v_mps: float, w_radps: float, dt_s: float) -> None:
        """The wheel command: drive at the body twist (v_mps, w_radps) for dt_s seconds (0 < dt_s <=
        `MAX_DRIVE_S`). A zero twist is a stop with the brakes on, whatever dt_s (also 0). The body
        keeps its own wheel limits."""
        ...

    def see_robots(self, discs: FloatArray) -> None:
        """The other robots the fleet reports near this one, (R, 3) rows (x_m, y_m, radius_m), given
        before each `scan`. The simulated body puts them in its world so its sensor sees them; a real
        body, whose sensor sees the robots themselves, ignores them."""
        ...

    def scan(self) -> RangeScan:
        """The newest range scan, taken at `pose` (the core stamps it with its tick time)."""
        ...


__all__ = ["MAX_DRIVE_S", "Body", "FloatArray", "Pose2D", "RangeScan"]
