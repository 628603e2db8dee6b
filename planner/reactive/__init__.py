"""Reactive control around moving obstacles: NEO (exact closest points) and NEO-SS (the learned distance D).

Both controllers are one QP (``ReactiveController``) built once and assembled from small terms: the
pose servo and manipulability objective (``tasks``), joint-limit and obstacle velocity dampers
(``limits``, ``neo``, ``neoss``). ``sim`` draws and simulates moving-sphere scenarios, seen as exact
spheres, noisy surface samples or a depth-camera cloud (``Sensing``) and judged by the exact geometry;
``planner.bench.reactive`` compares the controllers.
"""

from .configuration import ArmConfiguration
from .controller import ControllerSettings, QPData, QPSolver, ReactiveController, StepResult, build_servo
from .limits import Constraint, DamperSettings, JointLimitDamper, Limit, damper_constraint
from .neo import ClosestPointObstacles, ExactCloudObstacles, build_neo
from .neoss import LearnedObstacles, SelfCollisionDamper, SelfPenalty, WorstPoints, build_neoss
from .sim import MovingSphere, RunResult, Scenario, ScenarioSettings, Sensing, make_scenario, reach_exists, simulate
from .tasks import ManipulabilityTask, PoseTask, manipulability_and_gradient
from .world import Observation

__all__ = [
    "ArmConfiguration",
    "ClosestPointObstacles",
    "Constraint",
    "ControllerSettings",
    "DamperSettings",
    "ExactCloudObstacles",
    "JointLimitDamper",
    "LearnedObstacles",
    "Limit",
    "ManipulabilityTask",
    "MovingSphere",
    "Observation",
    "PoseTask",
    "QPData",
    "QPSolver",
    "ReactiveController",
    "RunResult",
    "Scenario",
    "ScenarioSettings",
    "SelfCollisionDamper",
    "SelfPenalty",
    "Sensing",
    "StepResult",
    "WorstPoints",
    "build_neo",
    "build_neoss",
    "build_servo",
    "damper_constraint",
    "make_scenario",
    "manipulability_and_gradient",
    "reach_exists",
    "simulate",
]
