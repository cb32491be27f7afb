"""The robot's side of central control (robot_agent.central_mode): which wheel command from the edge is
in effect when (`CommandFollower`), and where the robot is on its route and how far off it
(`TrackingMeter`), measured on board because the pilot that would measure it runs on the edge.
"""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt

from robot_agent.paths import ReferencePath
from robot_agent.pilot import PilotConfig, densify
from shared.messages import RobotMode, WheelCommand


class TrackingMeter:
    """Where a robot is on the released part of its route and how far off it, measured on its true pose,
    for a robot whose pilot runs elsewhere (central control mode).

    The deviation counts as on board (`PilotCommand.lateral_dev_m`): the projection on the same
    densified path with the same windowed search, counted only while the decision's mode is "tracking",
    and only once the robot has first come within `settle_band_m` of the path since the route was set
    or since the behaviours last drove (modes "avoiding" / "approaching").
    """

    def __init__(self, config: PilotConfig | None = None) -> None:
        self.config = config or PilotConfig()
        self.path: ReferencePath | None = None
        self._dense_to_route: npt.NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._segment = 0
        self._settled = False

    def set_path(self, points: list[tuple[float, float]]) -> None:
        """Measure against these map-frame points (m) from now on (fewer than two distinct: nothing)."""
        self._segment, self._settled = 0, False
        try:
            dense, self._dense_to_route = densify(points, self.config.sample_step_m)
            self.path = ReferencePath(dense, name="route")
        except ValueError:
            self.path, self._dense_to_route = None, np.zeros(0, dtype=np.intp)

    def measure(self, x_m: float, y_m: float, mode: RobotMode) -> tuple[float, int, float | None]:
        """(s_m: arc length of the foot point, segment: the route segment it is on, lateral_dev_m: the
        signed deviation that counts, or None) for the robot at (x_m, y_m) driving in `mode`."""
        if self.path is None:
            return 0.0, 0, None
        proj = self.path.project(x_m, y_m, hint=self._segment)
        self._segment = proj.segment
        segment = int(self._dense_to_route[min(proj.segment, len(self._dense_to_route) - 1)])
        if mode in ("avoiding", "approaching"):
            self._settled = False
        if mode != "tracking":
            return proj.s_m, segment, None
        self._settled = self._settled or abs(proj.lateral_dev_m) <= self.config.settle_band_m
        return proj.s_m, segment, proj.lateral_dev_m if self._settled else None


class CommandFollower:
    """The robot's side of central control: which wheel command is in effect when.

    The newest command wins, ordered by (for_seq, seq): for_seq is the robot's own scan counter, so the
    order survives a restart of the controller host. A command takes effect when it is received and
    lapses `timeout_s` later: a robot that hears nothing newer stops (the safe behaviour of a centrally
    controlled robot). `rejected` counts commands that are not newer, or answer a scan never sent.
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_ns = int(timeout_s * 1e9)
        self.command: WheelCommand | None = None
        self.received_ns = 0  # when `command` was received, on the tick clock
        self.rejected = 0
        self._order: tuple[int, int] | None = None
        self._previous: tuple[float, float, int] | None = None  # (v, w, received_ns) before `command`

    def offer(self, cmd: WheelCommand, *, received_ns: int, newest_scan_seq: int) -> bool:
        """Take in a command received at `received_ns`; returns whether it is now the one in effect."""
        order = (cmd.for_seq, cmd.seq)
        if cmd.for_seq > newest_scan_seq or (self._order is not None and order <= self._order):
            self.rejected += 1
            return False
        self._order = order
        self.command, self.received_ns = cmd, received_ns
        return True

    def fresh(self, now_ns: int) -> bool:
        """Whether a command is in effect at `now_ns` (received at most `timeout_s` ago)."""
        return self.command is not None and now_ns - self.received_ns <= self.timeout_ns

    def twists(self, start_ns: int, end_ns: int) -> list[tuple[float, float, float]]:
        """The (dt_s, v_mps, w_radps) pieces to drive over [start_ns, end_ns]: the command that was in
        effect at the start until the newest one's receipt (clamped into the interval), each only until
        it lapses, then a stop. Call once per interval, in order."""
        current = None
        if self.command is not None:
            taken_ns = min(max(self.received_ns, start_ns), end_ns)
            current = (self.command.v_mps, self.command.w_radps, taken_ns, self.received_ns)

        def twist_at(t_ns: int) -> tuple[float, float]:
            if current is not None and t_ns >= current[2]:
                return (current[0], current[1]) if t_ns - current[3] < self.timeout_ns else (0.0, 0.0)
            if self._previous is not None and t_ns - self._previous[2] < self.timeout_ns:
                return self._previous[0], self._previous[1]
            return 0.0, 0.0

        marks = {start_ns, end_ns}
        if current is not None:
            marks |= {current[2], current[3] + self.timeout_ns}
        if self._previous is not None:
            marks.add(self._previous[2] + self.timeout_ns)
        points = sorted(t for t in marks if start_ns <= t <= end_ns)
        pieces: list[tuple[float, float, float]] = []
        for a, b in itertools.pairwise(points):
            v, w = twist_at(a)
            if pieces and pieces[-1][1:] == (v, w):
                pieces[-1] = (pieces[-1][0] + (b - a) / 1e9, v, w)
            else:
                pieces.append(((b - a) / 1e9, v, w))
        if current is not None:
            self._previous = (current[0], current[1], current[3])
        return pieces


__all__ = ["CommandFollower", "TrackingMeter"]
