"""Inequality rows of the reactive QP (mink-style limits): each returns ``Constraint(G, h)``, G qdot <= h.

Every row here is a velocity damper (Faverjon & Tournassoud, as used by NEO): for a distance d(q, t)
with gradient dd/dq, the row -dd/dq qdot <= xi (d - d_s) / (d_i - d_s) + r_o lets d shrink at most at
rate xi (d - d_s) / (d_i - d_s) (zero at d_s), where r_o is the obstacle's own contribution to the
rate of d (NEO: its velocity along the normal; NEO-SS: minus the speed bound). Below d_s the
recovery demand is capped at xi, so a violated damper asks for a finite rate, not an impossible one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from ..errors import InputError
from .configuration import ArmConfiguration
from .world import Observation


class Constraint(NamedTuple):
    """Rows G qdot <= h over the joint velocities; a controller pads them to its fixed row count."""

    G: np.ndarray  # (m, n)
    h: np.ndarray  # (m,); +inf marks an inactive row


class Limit(Protocol):
    """A source of at most ``max_rows`` inequality rows, recomputed every control step."""

    max_rows: int

    def compute_qp_inequalities(self, conf: ArmConfiguration, world: Observation) -> Constraint: ...


@dataclass(frozen=True)
class DamperSettings:
    """A velocity damper: active below ``influence``, never letting the distance fall below ``stop``.

    Units are those of the distance it guards (m for obstacles, rad for joint limits, the penalty's
    own unit for self-collision); ``gain`` is that unit per second.
    """

    influence: float  # d_i: the row is inactive above this distance
    stop: float  # d_s: the distance the damper holds
    gain: float  # xi: approach rate allowed at d_i (distance unit / s)

    def __post_init__(self):
        if not self.influence > self.stop or not self.gain > 0:
            raise InputError(f"damper needs influence > stop and gain > 0; got {self}")

    def bound(self, d: np.ndarray) -> np.ndarray:
        """(m,) allowed approach rate xi (d - d_s) / (d_i - d_s), capped below at -xi; +inf where d >= d_i."""
        d = np.asarray(d, dtype=float)
        rate = self.gain * np.maximum((d - self.stop) / (self.influence - self.stop), -1.0)
        return np.where(d < self.influence, rate, np.inf)


def damper_constraint(
    d: np.ndarray, grad: np.ndarray, obstacle_rate: np.ndarray, settings: DamperSettings
) -> Constraint:
    """Rows -grad qdot <= bound(d) + obstacle_rate for distances d (m,) with gradients dd/dq (m, n)."""
    return Constraint(-np.asarray(grad, dtype=float), settings.bound(d) + obstacle_rate)


class JointLimitDamper:
    """NEO's joint-limit dampers: two rows per joint, on q - q_lower and q_upper - q (rad). Never relaxed: the
    controller's row relaxation leaves them hard (``relaxable``)."""

    relaxable = False

    def __init__(self, lower: np.ndarray, upper: np.ndarray, settings: DamperSettings):
        self.lower, self.upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        self.settings = settings
        n = len(self.lower)
        self.max_rows = 2 * n
        self._grad = np.vstack([np.eye(n), -np.eye(n)])  # d(q - lower)/dq, d(upper - q)/dq

    def compute_qp_inequalities(self, conf: ArmConfiguration, world: Observation) -> Constraint:
        d = np.concatenate([conf.q - self.lower, self.upper - conf.q])
        return damper_constraint(d, self._grad, np.zeros(len(d)), self.settings)
