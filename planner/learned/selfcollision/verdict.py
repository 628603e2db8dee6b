"""How well a self-collision model judges: caught, kept and accuracy at its thresholds, the calibrated verdict
threshold, and the score histogram."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ... import validate
from ...errors import InputError
from ...files import save_figure
from ...robot.arm import Robot
from .data import uniform_split
from .model import SelfCollisionModel
from .settings import COLLIDING, FREE, SelfCollisionSettings


def caught_threshold(scores: np.ndarray, labels: np.ndarray, target: float) -> float:
    """Smallest threshold t with fraction(S < t) >= target over the colliding configurations (midpoint)."""
    s = np.sort(scores[labels == COLLIDING])
    j = math.ceil(target * len(s)) - 1
    return float(0.5 * (s[j] + s[j + 1])) if j + 1 < len(s) else float(np.nextafter(s[j], np.inf))


def rates(scores: np.ndarray, labels: np.ndarray, threshold: float) -> dict[str, float]:
    """accuracy, caught (colliding with S < t) and kept (free with S >= t) at threshold t."""
    said = np.where(scores < threshold, COLLIDING, FREE)
    colliding = labels == COLLIDING
    return {
        "threshold": float(threshold),
        "accuracy": float(np.mean(said == labels)),
        "caught": float(np.mean(said[colliding] == COLLIDING)) if colliding.any() else float("nan"),
        "kept": float(np.mean(said[~colliding] == FREE)) if (~colliding).any() else float("nan"),
    }


def verdict_table(scores: np.ndarray, labels: np.ndarray, model: SelfCollisionModel) -> dict:
    return {
        "configurations": len(labels),
        "colliding": int(np.sum(labels == COLLIDING)),
        "verdict": rates(scores, labels, model.threshold),
        "mu_sigma": rates(scores, labels, model.mu - model.sigma),
        "zero": rates(scores, labels, 0.0),
    }


def evaluate(robot: Robot, model: SelfCollisionModel, q, labels) -> dict:
    """Accuracy, caught and kept of ``model`` on configurations q (B, n) with labels (B,) (+1 free, -1 colliding).

    Reported at the verdict threshold, at mu - sigma and at S = 0.
    """
    model.check_robot(robot)
    Q = validate.configurations(q, robot.n)
    y = validate.finite_array(labels, "labels", (len(Q),))
    if not np.all(np.isin(y, (FREE, COLLIDING))):
        raise InputError(f"labels must be +1 (free) or -1 (colliding); got values {np.unique(y)[:5]}")
    return verdict_table(model.score(Q), y.astype(np.int8), model)


def evaluate_selfcollision(
    robot: Robot, model: SelfCollisionModel, settings: SelfCollisionSettings | None = None, progress: bool = True
) -> dict:
    """The table on the plain uniform test set (regenerated from the settings, cached).

    ``settings`` default to those stored in the model's metadata (else the defaults).
    """
    if settings is None:
        settings = SelfCollisionSettings.from_dict(model.metadata.get("settings", {}))
    test = uniform_split(robot, "test", settings.test, settings.seed, progress)
    return {
        "test": evaluate(robot, model, test["q"], test["y"]),
        "seed": settings.seed,
        "support_vectors": len(model.dual_coef),
        "threshold_rule": model.metadata.get("threshold_rule", ""),
    }


def plot_scores(model: SelfCollisionModel, q, labels, path: str | Path) -> Path:
    """Histogram of S for free vs colliding configurations (paper Fig. 5a), with the thresholds; a PNG."""
    from matplotlib.figure import Figure  # no pyplot: a caller's backend (a notebook's) is left alone

    s, y = model.score(q), np.asarray(labels)
    bins = np.linspace(np.quantile(s, 0.001), np.quantile(s, 0.999), 120)
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    ax.hist(s[y == FREE], bins, density=True, alpha=0.6, label=f"free ({np.sum(y == FREE)})", color="tab:blue")
    ax.hist(
        s[y == COLLIDING], bins, density=True, alpha=0.6, label=f"colliding ({np.sum(y == COLLIDING)})", color="tab:red"
    )
    for value, name, style in (
        (model.threshold, "verdict threshold", "-"),
        (model.mu - model.sigma, "mu - sigma", "--"),
        (model.mu + model.sigma, "mu + sigma", ":"),
        (0.0, "S = 0", "-."),
    ):
        ax.axvline(value, color="k", linestyle=style, linewidth=1, label=f"{name} ({value:.2f})")
    ax.set_xlabel("SVM score S(q)  (positive = free)")
    ax.set_ylabel("density")
    ax.set_title(f"{model.robot_name}: self-collision scores on {len(y)} uniform test configurations")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=120)
    return path
