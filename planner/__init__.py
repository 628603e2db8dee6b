"""planner: collision-free motion for robot arms with a learned, differentiable collision distance.

>>> import planner
>>> robot = planner.Robot.load("panda")
>>> model = planner.load_model("panda")
>>> result = planner.solve(start, goal, pointcloud)
"""

from importlib.metadata import PackageNotFoundError, version

from .camera import DepthCamera, camera_rig, capture_cloud
from .cloud import CloudCollision, estimate_radius, filter_robot, voxel_downsample
from .cloudio import load_cloud, save_cloud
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

try:
    __version__ = version("planner")
except PackageNotFoundError:  # a source tree that was not installed
    __version__ = "0.0.0+unknown"

__all__ = [
    "CloudCollision",
    "CollisionModel",
    "DepthCamera",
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
    "camera_rig",
    "capture_cloud",
    "estimate_radius",
    "filter_robot",
    "ik",
    "load_cloud",
    "load_mbm_problem",
    "load_model",
    "load_problems",
    "load_scene",
    "save_cloud",
    "solve",
    "voxel_downsample",
]
