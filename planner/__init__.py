"""planner: collision-free motion for robot arms with a learned, differentiable collision distance."""

from .errors import InputError, ModelError, PlannerError, ProblemError, RobotError
from .geometry import Obstacle
from .model import CollisionModel, load_model
from .robot import Robot

__all__ = [
    "CollisionModel",
    "InputError",
    "ModelError",
    "Obstacle",
    "PlannerError",
    "ProblemError",
    "Robot",
    "RobotError",
    "load_model",
]
