"""Which robots have a plan, and their goals from the task generator: a plan is made (with its first goal)
for a robot whose token is present or that the scenario lists, never for data under made-up ids; a
robot the registry evicted loses its plan and its station; a robot that has dwelt at its goal gets the
next task's goal. New tasks (first ones included) go out at most `per_pass` in one loop pass, those that
waited longest first: fifty robots that come up at once get theirs over a few passes, and what else comes
in meanwhile (a sighting, a pose) is taken between them, not behind fifty routes."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

from edge_server.fleet_state import FleetState, Radii
from edge_server.routes import RobotPlan
from edge_server.tasks import TaskGenerator
from shared.maps.scenario import ScenarioRobot
from shared.messages import Goal

log = logging.getLogger(__name__)


class PlanBook:
    """Makes, hands goals to and forgets the plans in `state.plans` (the module docstring). `tasks_on`:
    hand out the task generator's goals (else only the scenario's own goals and clients' goals)."""

    def __init__(
        self,
        state: FleetState,
        *,
        robots: Sequence[ScenarioRobot],
        tasks: TaskGenerator,
        tasks_on: bool,
        radii: Radii,
        clock_ns: Callable[[], int],
    ) -> None:
        self._state = state
        self._robots: dict[str, ScenarioRobot] = {}
        for r in robots:
            self._robots.setdefault(r.robot_id, r)  # the first of an id, as the scenario lists them
        self._tasks = tasks
        self._tasks_on = tasks_on
        self._radii = radii
        self._clock_ns = clock_ns
        self._asked: dict[str, int] = {}  # robot -> the generator's `changes` when it was last asked
        self._first_due: dict[str, int] = {}  # robot -> since when its new plan waits for its first task

    def plan_for(self, robot_id: str) -> RobotPlan:
        """The robot's plan, created (with its first goal) if it has none."""
        plans = self._state.plans
        plan = plans.get(robot_id)
        if plan is None:
            plan = plans[robot_id] = RobotPlan(robot_id, self._radii(robot_id))
            robot = self._robots.get(robot_id)
            if self._tasks_on and self._tasks.stations:
                self._first_due[robot_id] = self._clock_ns()  # hand_out_tasks gives it (a few per pass)
            elif self._tasks_on and robot is not None and robot.goal is not None:
                goal = self._tasks.first_goal(robot, self._clock_ns(), self._where(robot_id))
                if goal is not None:  # else it waits for a free station where it stands
                    plan.set_goal(goal)
            elif robot is not None and robot.goal is not None:
                plan.set_goal(Goal(robot_id, f"{robot_id}-g0", self._clock_ns(), *robot.goal))
        return plan

    def plan_if_known(self, robot_id: str, *, any_record: bool = False) -> RobotPlan | None:
        """The robot's plan, created for a robot whose token is present or that the scenario lists
        (with `any_record`, also for one the registry holds a pose or status of); None for others, so
        data under made-up ids neither grows `plans` nor claims stations."""
        if robot_id in self._state.plans or robot_id in self._robots:
            return self.plan_for(robot_id)
        rec = self._state.registry.peek(robot_id)
        if rec is not None and (rec.alive or any_record):
            return self.plan_for(robot_id)
        return None

    def forget_evicted(self) -> set[str]:
        """Drop the plans (and stations) of robots the registry evicted (gone, and beyond its bound) and
        their clock offsets; returns the ids kept (the registry's and the scenario's robots)."""
        keep = set(self._state.registry.known_ids()) | set(self._robots)
        for rid in [r for r in self._state.plans if r not in keep]:
            del self._state.plans[rid]
            self._first_due.pop(rid, None)
            self._tasks.release(rid)
        offsets = self._state.clock_offsets
        for rid in [r for r in offsets if r not in keep]:
            del offsets[rid]
        return keep

    def hand_out_tasks(self, now: int, dwell_s: float, per_pass: int = 0) -> None:
        """Hand the next task's goal (a new plan's first) to every alive robot that has dwelt at its goal
        `dwell_s`, waits for a free station or has a new plan, those that have waited longest first; at
        most `per_pass` of them (0: all), the rest in the next passes. A goal is stamped when it is
        decided (its goal-to-route latency starts there), not at `now`, the pass's start."""
        if not (self._tasks_on and self._tasks.stations):
            return
        alive = set(self._state.registry.alive_ids())
        tasks = self._tasks
        plans = self._state.plans
        for rid in list(self._first_due):
            plan = plans.get(rid)
            if plan is None or plan.goal is not None or plan.goal_reached_ns:
                del self._first_due[rid]  # it has a goal from elsewhere (a client's, a peer's): no first task
        # a first task waits for the robot's first pose: its route starts there (and its spot is chosen
        # by where it stands), so a goal given before would only wait for it
        due = [
            (since, rid)
            for rid, since in self._first_due.items()
            if rid in alive and self._where(rid) is not None
        ]
        for rid, plan in plans.items():
            if rid not in alive or rid in self._first_due:
                continue
            since = tasks.waiting_since(rid)
            if (
                since is not None
                and tasks.parking_spot(rid) is not None
                and self._asked.get(rid) == tasks.changes
            ):
                continue  # it waits at its spot and no station or spot has changed hands since it was asked
            if since is not None or (plan.goal_reached_ns and now - plan.goal_reached_ns >= dwell_s * 1e9):
                due.append((since or now, rid))
        due.sort()
        stamp = self._clock_ns()  # when the goals are decided: later than `now`, the pass's start
        for _since, rid in due[:per_pass] if per_pass > 0 else due:
            where = self._where(rid)
            if self._first_due.pop(rid, None) is not None:
                goal = tasks.first_goal(self._robots.get(rid) or rid, stamp, where)
            else:
                goal = tasks.next_goal(rid, stamp, where)
            self._asked[rid] = tasks.changes
            if goal is not None:
                plans[rid].set_goal(goal)

    def _where(self, robot_id: str) -> tuple[float, float] | None:
        """The robot's latest position the registry holds (None: none)."""
        rec = self._state.registry.peek(robot_id)
        if rec is None or rec.pose is None:
            return None
        return (rec.pose.x_m, rec.pose.y_m)

    def adopt_goals(self) -> None:
        """Make the task generator continue after every plan's goal (a standby taking over: the goals
        it followed were another edge's)."""
        for _rid, plan in sorted(self._state.plans.items()):
            if plan.goal is not None:
                self._tasks.adopt(plan.goal)


__all__ = ["PlanBook"]
