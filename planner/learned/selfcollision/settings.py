"""The settings of one self-collision training run, and the labels and streams every part of it shares."""

from __future__ import annotations

from dataclasses import dataclass, fields

from ...errors import InputError

NORM_MODES = ("symmetric", "unit")  # x in [-1, 1] or in [0, 1] at the joint limits
FREE, COLLIDING = 1, -1  # labels (the paper's convention: positive = free)
SPLITS = {"train": 0, "validation": 1, "test": 2, "search": 3}  # rng stream per split


@dataclass(frozen=True)
class SelfCollisionSettings:
    """Data sizes, boundary sampling, hyper-parameter grid and verdict rule of one training run.

    ``boundary``: number of (free, colliding) pairs added to the training set, each bisected
    ``bisection_steps`` times with the exact check; both ends of the final bracket are kept (2 samples
    per pair). ``search_train``/``search_keep``: the successive-halving search (see ``search``); the chosen
    setting is then refit on the whole training set.
    ``target_caught``: the verdict threshold is the validation score below which this fraction of the
    colliding validation configurations falls; None uses the paper's S < mu - sigma.
    Defaults (measured on the Panda): 200 k uniform configurations beat 100 k plus any boundary set at equal
    support-vector count, and 3,000 pairs bisected twice add about 0.007 kept at 0.99 caught; more pairs
    add support vectors (nearly every bisected sample becomes one) without gain. The larger validation
    set (100 k, about 6,000 colliding) pins the quantile that sets the verdict threshold; its sampling
    error there is about 0.0013, so a target of 0.993 keeps caught >= 0.99 on fresh data with ~99 %
    confidence (at 0.99 the 50 k test set caught 0.989).
    """

    train: int = 200_000
    validation: int = 100_000
    test: int = 50_000
    boundary: int = 3_000
    bisection_steps: int = 2
    norm_modes: tuple[str, ...] = ("symmetric", "unit")
    Cs: tuple[float, ...] = (20.0, 50.0)
    gammas: tuple[float, ...] = (0.5, 1.0, 2.0)
    colliding_weights: tuple[float, ...] = (1.0, 2.0)  # class weight of the colliding class (free: 1)
    search_train: tuple[int, ...] = (30_000, 100_000)  # subset size per search stage
    search_keep: int = 4  # kernels kept after each stage
    target_caught: float | None = 0.993
    seed: int = 0

    def __post_init__(self):
        for name in ("train", "validation", "test"):
            if getattr(self, name) < 10:
                raise InputError(f"SelfCollisionSettings.{name} must be at least 10; got {getattr(self, name)}")
        if self.boundary < 0 or self.bisection_steps < 0:
            raise InputError(f"boundary and bisection_steps must be >= 0; got {self.boundary}, {self.bisection_steps}")
        bad = sorted(set(self.norm_modes) - set(NORM_MODES))
        if bad or not self.norm_modes:
            raise InputError(f"norm_modes must be a non-empty subset of {NORM_MODES}; got {self.norm_modes}")
        if not (self.Cs and self.gammas and self.colliding_weights):
            raise InputError("Cs, gammas and colliding_weights must each hold at least one value")
        if min(self.Cs) <= 0 or min(self.gammas) <= 0 or min(self.colliding_weights) <= 0:
            raise InputError(
                f"C, gamma and class weights must be > 0; got {self.Cs}, {self.gammas}, {self.colliding_weights}"
            )
        if not self.search_train or min(self.search_train) < 10 or self.search_keep < 1:
            raise InputError(
                f"search_train must list subset sizes >= 10 and search_keep must be >= 1; got {self.search_train}, "
                f"{self.search_keep}"
            )
        if self.target_caught is not None and not 0 < self.target_caught < 1:
            raise InputError(f"target_caught must be in (0, 1) or None; got {self.target_caught}")

    @classmethod
    def small(cls, count: int, seed: int = 0) -> SelfCollisionSettings:
        """A quick run on ``count`` configurations per split and a one-point grid (tests, smoke runs)."""
        return cls(
            train=count,
            validation=count,
            test=count,
            boundary=max(count // 20, 1),
            norm_modes=("symmetric",),
            Cs=(50.0,),
            gammas=(1.0,),
            colliding_weights=(1.0,),
            search_train=(count,),
            seed=seed,
        )

    @classmethod
    def from_dict(cls, values: dict) -> SelfCollisionSettings:
        """Settings from their JSON form (lists back to tuples); unknown keys are ignored."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in known})
