"""planner: collision-free motion for robot arms with a learned, differentiable collision distance.

>>> import planner
>>> robot = planner.Robot.load("panda")
>>> model = planner.load_model("panda")
>>> result = planner.solve(start, goal, pointcloud)
"""

from .errors import InputError, ModelError, PlannerError, ProblemError, RobotError
from .geometry import Obstacle
from .ik import IKResult, IKSettings, Pose, ik
from .model import CollisionModel, load_model
from .planning import PlanOptions, solve
from .result import PlanResult
from .robot import Robot
from .scene import Problem, Scene, load_mbm_problem, load_problems, load_scene
from .seed import SeedSettings
from .trajopt import TrajectoryOptimiser, TrajOptSettings
from .verify import PathChecker

__all__ = [
    "CollisionModel",
    "IKResult",
    "IKSettings",
    "InputError",
    "ModelError",
    "Obstacle",
    "PathChecker",
    "PlanOptions",
    "PlanResult",
    "PlannerError",
    "Pose",
    "Problem",
    "ProblemError",
    "Robot",
    "RobotError",
    "Scene",
    "SeedSettings",
    "TrajOptSettings",
    "TrajectoryOptimiser",
    "ik",
    "load_mbm_problem",
    "load_model",
    "load_problems",
    "load_scene",
    "solve",
]
