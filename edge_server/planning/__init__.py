"""Global planning on the edge: one planner interface, planners chosen by name.

`make_planner(name)` loads the built-in planners on first use: `sa` (the method), the baselines
`astar`, `thetastar`, `anyangle`, `apf`, `rrtstar` (OMPL, an optional extra), and the exact reference
`visibility`.
"""

from edge_server.planning.base import (
    BUILTIN_PLANNERS,
    PlanBudget,
    PlanFailure,
    Planner,
    PlanProblem,
    PlanResult,
    make_planner,
    path_length,
    planner_names,
    register,
)
from edge_server.planning.world import PlanningWorld

__all__ = [
    "BUILTIN_PLANNERS",
    "PlanBudget",
    "PlanFailure",
    "PlanProblem",
    "PlanResult",
    "Planner",
    "PlanningWorld",
    "make_planner",
    "path_length",
    "planner_names",
    "register",
]
