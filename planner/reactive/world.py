"""``Observation``: what the controllers see of the moving obstacles at one control step."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import validate
from ..errors import InputError
from ..world.obstacle import Obstacle


@dataclass(frozen=True)
class Observation:
    """The obstacles at one instant, in the robot base frame.

    NEO reads the exact primitives and their velocities; NEO-SS reads only the point cloud, its
    cluster labels (one per segmented obstacle; None: one cluster) and a bound on how fast any of
    its points moves. Shapes are checked here, where the data enter.
    """

    obstacles: tuple[Obstacle, ...] = ()
    velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (k, 3) m/s, one per obstacle
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3) m, surface samples
    labels: np.ndarray | None = None  # (N,) int cluster of each point
    speed_bound: float = 0.0  # m/s, maximum speed of any obstacle point

    def __post_init__(self):
        velocities = validate.finite_array(self.velocities, "velocities", (len(self.obstacles), 3))
        points = validate.finite_array(self.points, "points", (None, 3))
        labels = np.zeros(len(points), dtype=int) if self.labels is None else np.asarray(self.labels)
        if labels.shape != (len(points),) or not np.issubdtype(labels.dtype, np.integer):
            raise InputError(f"labels must be {len(points)} integers, one per point; got {labels.dtype} {labels.shape}")
        if not (np.isfinite(self.speed_bound) and self.speed_bound >= 0):
            raise InputError(f"speed_bound must be a finite speed >= 0 m/s; got {self.speed_bound}")
        object.__setattr__(self, "velocities", velocities)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "labels", labels)
