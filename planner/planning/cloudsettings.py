"""``CloudSettings``: how ``solve`` plans against a point cloud, one field per setting (``PlanOptions.cloud``).

The measurements behind each default are on the tuning page (``docs/tuning.md``), not here."""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from typing import get_args

import numpy as np

from .. import validate
from ..errors import InputError
from ..world.surface import SurfaceSettings
from .seed import Simplifier


@dataclass(frozen=True)
class CloudSettings:
    """The cloud certificate, the cloud the learned rows see, the seed against a cloud, and the self filter."""

    radius: float | None = None  # m, r of the cloud certificate; None: estimated from the cloud's spacing
    cell: float = 0.015  # m, voxel cell of the cloud the learned rows see (the exact check sees every point)
    clearance: float = 0.015  # m beyond r: the learned clearance asked in the path's interior
    ramp: float = 0.025  # m per waypoint: the learned clearance's growth away from the endpoints (rho climbs ~1 cm)
    floor: float = 0.005  # m beyond r: the learned clearance asked wherever the seed ran closer
    max_iter: int | None = None  # IPOPT iterations per round; None: by the cloud's density (``solver.cloud_ipopt``)
    seed_resolution: float = 0.05  # rad between the seed's motion checks (``SeedSettings.resolution`` without one)
    seed_simplifier: Simplifier = "full"  # the seed's simplifier: smoothed paths keep off the surfaces, shortcuts hug
    scene_density: float = 1500.0  # points per m^2 the learned rows sample from a scene's primitives
    self_filter: bool = True  # remove the cloud points on the robot at the start (a camera sees the arm too)
    self_filter_padding: float = 0.02  # m around the robot's bodies that the self filter removes
    surface: SurfaceSettings | None = field(default_factory=SurfaceSettings)  # surface certificate; None: points alone

    def __post_init__(self):
        if self.radius is not None and not _is_length(self.radius, 0.0):
            raise InputError(f"CloudSettings.radius must be None (estimate) or a length >= 0 in m; got {self.radius!r}")
        given = self.max_iter
        if given is not None and (isinstance(given, bool) or not isinstance(given, int) or given < 1):
            raise InputError(
                f"CloudSettings.max_iter must be None (by the cloud's density) or an int >= 1 (IPOPT iterations); "
                f"got {given!r}"
            )
        validate.positive(self.seed_resolution, "CloudSettings.seed_resolution", "rad")
        validate.positive(self.scene_density, "CloudSettings.scene_density", "points per m^2")
        validate.choice(self.seed_simplifier, get_args(Simplifier), "CloudSettings.seed_simplifier")
        for name, least in (("cell", 1e-4), ("clearance", 0.0), ("ramp", 0.0), ("floor", 0.0)):
            _length(getattr(self, name), name, least)
        _length(self.self_filter_padding, "self_filter_padding", 0.0)
        if self.surface is not None and not isinstance(self.surface, SurfaceSettings):
            raise InputError(
                "CloudSettings.surface must be a planner.world.surface.SurfaceSettings or None (the points' "
                f"certificate alone); got {type(self.surface).__name__}"
            )


def _is_length(value, least: float) -> bool:
    """Whether ``value`` is a real number (not a bool), finite and >= ``least``."""
    return (
        isinstance(value, numbers.Real) and not isinstance(value, bool) and bool(np.isfinite(value)) and value >= least
    )


def _length(value, name: str, least: float) -> None:
    """An ``InputError`` naming ``CloudSettings.<name>`` unless ``value`` is a finite length >= ``least`` (m)."""
    if not _is_length(value, least):
        raise InputError(f"CloudSettings.{name} must be a finite length >= {least:g} m; got {value!r}")
