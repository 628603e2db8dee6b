"""planner: collision-free motion for robot arms with a learned, differentiable collision distance.

>>> import planner
>>> robot = planner.Robot.load("panda")
>>> model = planner.load_model("panda")
>>> result = planner.solve(start, goal, pointcloud)
"""

from . import parallel  # planner.parallel.where(scheduler=..., workers=...): where the parallel loops run
from .cache import clear_caches
from .errors import InputError, ModelError, PlannerError, ProblemError, RobotError
from .learned.model import CollisionModel, load_model
from .planning import constraints
from .planning.cartesian import Approach, CartesianSettings, Retreat, solve_cartesian
from .planning.cloudsettings import CloudSettings
from .planning.ik import IKResult, IKSettings, Pose, ik
from .planning.result import PlanResult
from .planning.seed import SeedSettings
from .planning.solver import PlanOptions, solve
from .planning.trajopt import TrajectoryOptimiser, TrajOptSettings
from .planning.verify import PathChecker
from .robot.arm import Robot
from .world.attached import Attached, attach_from_scene
from .world.bags import read_bag_cloud, read_bag_depth, read_bag_trajectory, read_bag_view, write_bag_trajectory
from .world.camera import DepthCamera, camera_rig, capture_cloud, capture_views
from .world.cloud import CloudCollision, estimate_radius, filter_robot, robot_points, voxel_downsample
from .world.cloudio import load_cloud, save_cloud
from .world.depth import cloud_from_depth, fuse_clouds
from .world.obstacle import Obstacle
from .world.scene import Problem, Scene, load_mbm_problem, load_problems, load_scene
from .world.surface import DepthView, SurfaceSettings

# public names whose modules import torch (training) or matplotlib (rendering): loaded on first use, so that
# ``import planner`` and planning stay free of both
_LAZY = {
    "SdfDataSettings": ("planner.learned.sdf.data", "SdfDataSettings"),
    "generate_sdf_data": ("planner.learned.sdf.data", "generate"),
    "SdfTrainSettings": ("planner.learned.sdf.train", "SdfTrainSettings"),
    "train_sdf": ("planner.learned.sdf.train", "train"),
    "reconstruct": ("planner.learned.sdf.reconstruct", "reconstruct"),
    "render_png": ("planner.tools.render", "render_png"),
}


def _version() -> str:
    """The installed distribution's version (``importlib.metadata``: 25 ms, paid by whoever asks)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("planner")
    except PackageNotFoundError:  # a source tree that was not installed
        return "0.0.0+unknown"


def __getattr__(name: str):
    if name == "__version__":
        globals()["__version__"] = value = _version()
        return value
    if name in _LAZY:
        import importlib

        module, attribute = _LAZY[name]
        value = getattr(importlib.import_module(module), attribute)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'planner' has no attribute {name!r}")


__all__ = [
    "Approach",
    "Attached",
    "CartesianSettings",
    "CloudCollision",
    "CloudSettings",
    "CollisionModel",
    "DepthCamera",
    "DepthView",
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
    "Retreat",
    "Robot",
    "RobotError",
    "Scene",
    "SdfDataSettings",
    "SdfTrainSettings",
    "SeedSettings",
    "SurfaceSettings",
    "TrajOptSettings",
    "TrajectoryOptimiser",
    "attach_from_scene",
    "camera_rig",
    "capture_cloud",
    "capture_views",
    "clear_caches",
    "cloud_from_depth",
    "constraints",
    "estimate_radius",
    "filter_robot",
    "fuse_clouds",
    "generate_sdf_data",
    "ik",
    "load_cloud",
    "load_mbm_problem",
    "load_model",
    "load_problems",
    "load_scene",
    "parallel",
    "read_bag_cloud",
    "read_bag_depth",
    "read_bag_trajectory",
    "read_bag_view",
    "reconstruct",
    "render_png",
    "robot_points",
    "save_cloud",
    "solve",
    "solve_cartesian",
    "train_sdf",
    "voxel_downsample",
    "write_bag_trajectory",
]
