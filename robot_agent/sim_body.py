"""The simulated body of a robot (a `robot_agent.body.Body`): differential-drive kinematics under
perturbations, the simulated floor and a range sensor that casts its beams into it.

It keeps two worlds of the same scenario: the one the sensor sees, which also holds the other robots
near this one (`see_robots`), and the ground truth that collisions are counted against, which holds
only the obstacles (a robot passing close by is the behaviours' business, not an obstacle contact).
"""

from __future__ import annotations

import dataclasses
import logging
import math

from robot_agent.body import FloatArray, Pose2D, RangeScan
from robot_agent.config import AgentConfig
from robot_agent.kinematics import DiffDriveParams, DiffDriveRobot, Perturbation
from robot_agent.sensor import RangeSensor
from robot_agent.world import SimWorld
from shared.maps.scenario import DEFAULT_ROBOT_RADIUS_M, Scenario

log = logging.getLogger(__name__)


def _wire_layout(sensor: RangeSensor) -> tuple[float, float]:
    """(angle_min_rad, angle_step_rad) of the sensor's beams, the layout of `RangeSensor.angles_rel_rad`."""
    if sensor.fov_rad >= 2.0 * math.pi - 1e-12:
        return -math.pi, 2.0 * math.pi / sensor.beams
    if sensor.beams > 1:
        return -0.5 * sensor.fov_rad, sensor.fov_rad / (sensor.beams - 1)
    return 0.0, 0.0


class SimBody:
    """A simulated robot at `start` (x_m, y_m, heading_rad) in `scenario`'s world.

    `robot` is its ground-truth kinematics, `world` what its `sensor` sees, `ground` what it collides
    with; `robot_id` names it in the log.
    """

    def __init__(
        self,
        robot_id: str,
        scenario: Scenario,
        start: Pose2D,
        *,
        params: DiffDriveParams,
        perturbation: Perturbation,
        sensor: RangeSensor,
    ) -> None:
        self.robot_id = robot_id
        self.robot = DiffDriveRobot(*start, params=params, perturbation=perturbation)
        self.world = SimWorld(scenario.grid, scenario.hidden_obstacles)
        self.ground = SimWorld(scenario.grid, scenario.hidden_obstacles)  # never holds robots
        self.sensor = sensor
        self._layout = (*_wire_layout(sensor), sensor.max_range_m)
        self._distance_m = 0.0
        self._collisions = 0
        self._in_contact = self.ground.collides(self.robot.x, self.robot.y, params.radius_m)

    @classmethod
    def of_robot(
        cls, robot_id: str, scenario: Scenario, config: AgentConfig, *, seed: int, start: Pose2D
    ) -> SimBody:
        """The body of robot `robot_id` (the scenario's radius, or the default one) as `config` sets up
        its perturbations and its sensor; `seed` seeds both (the sensor with seed + 1)."""
        radius_m = {r.robot_id: r.radius_m for r in scenario.robots}.get(robot_id, DEFAULT_ROBOT_RADIUS_M)
        sensor = RangeSensor(
            beams=config.sensor_beams,
            max_range_m=config.sensor_range_m,
            noise_m=config.sensor_noise_m,
            seed=seed + 1,
        )
        return cls(
            robot_id,
            scenario,
            start,
            params=DiffDriveParams(radius_m=radius_m),
            perturbation=dataclasses.replace(config.perturbation, seed=seed),
            sensor=sensor,
        )

    @property
    def pose(self) -> Pose2D:
        return self.robot.pose

    @property
    def twist(self) -> tuple[float, float]:
        return self.robot.twist

    @property
    def distance_m(self) -> float:
        return self._distance_m

    @property
    def collisions(self) -> int:
        return self._collisions

    def drive(self, v_mps: float, w_radps: float, dt_s: float) -> None:
        robot = self.robot
        x0, y0 = robot.x, robot.y
        if v_mps == 0.0 and w_radps == 0.0:
            # a stop is held with the brakes on: the velocity noise model does not make it creep
            robot.v_mps = robot.w_radps = 0.0
            return
        robot.step(v_mps, w_radps, dt_s)
        self._distance_m += math.hypot(robot.x - x0, robot.y - y0)
        contact = self.ground.collides(robot.x, robot.y, robot.params.radius_m)
        if contact and not self._in_contact:  # count entries into contact, not ticks
            self._collisions += 1
            log.warning("%s: collision with an obstacle at (%.2f, %.2f)", self.robot_id, robot.x, robot.y)
        self._in_contact = contact

    def see_robots(self, discs: FloatArray) -> None:
        self.world.set_dynamic_discs(discs)

    def scan(self) -> RangeScan:
        angles, ranges = self.sensor.scan(self.world, *self.robot.pose)
        return RangeScan(angles, ranges, *self._layout)


__all__ = ["SimBody"]
