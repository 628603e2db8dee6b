"""Accuracy of the link networks on data drawn independently of the training data (the paper's bands)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
from tqdm.auto import tqdm

from ...robot.arm import Robot
from .data import SdfDataSettings, load_or_generate
from .network import LinkSDF

NEAR, FAR = 0.1, 1.2  # m: "near" is d < 0.1, "far" is 0.1 <= d < 1.2


def _band_rmse_cm(err: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    near = truth < NEAR
    far = (truth >= NEAR) & (truth < FAR)
    return (
        float(100 * np.sqrt(np.mean(err[near] ** 2))) if near.any() else float("nan"),
        float(100 * np.sqrt(np.mean(err[far] ** 2))) if far.any() else float("nan"),
    )


@torch.no_grad()
def evaluate_bodies(
    robot: Robot, net: LinkSDF, settings: SdfDataSettings, n_jobs: int = 2, progress: bool = True
) -> dict:
    """Per-body RMSE (cm) in both bands on a fresh test set (``settings.seed`` must differ from training)."""
    data = load_or_generate(robot, settings, n_jobs=n_jobs, progress=progress)
    X, Y = torch.from_numpy(data["points"]), data["distance"]
    pred = torch.cat([net(X[:, i : i + 50000]) for i in range(0, X.shape[1], 50000)], dim=1).numpy()
    per_body = {}
    for k, name in enumerate(robot.bodies):
        near, far = _band_rmse_cm(pred[k] - Y[k], Y[k])
        per_body[name] = {
            "rmse_near_cm": near,
            "rmse_far_cm": far,
            "max_abs_near_cm": float(100 * np.abs(pred[k] - Y[k])[Y[k] < NEAR].max()),
        }
    return {
        "rmse_near_cm": float(np.mean([b["rmse_near_cm"] for b in per_body.values()])),
        "rmse_far_cm": float(np.mean([b["rmse_far_cm"] for b in per_body.values()])),
        "per_body": per_body,
        "test_points_per_body": int(Y.shape[1]),
        "test_seed": settings.seed,
    }


def evaluate_wholebody(
    robot: Robot, model, configurations: int = 100, points: int = 4000, seed: int = 2024, progress: bool = True
) -> dict:
    """RMSE (cm) of Gamma(q, p) against the exact whole-robot distance over random configurations.

    Per configuration, half the points are near the posed surfaces (surface samples plus noise of
    1 mm - 5 cm), half uniform in a box around the arm, so both bands are populated.
    """
    rng = np.random.default_rng(seed)
    full = model.to()
    full.cutoff = None
    errors, truths = [], []
    for q in tqdm(robot.random_configurations(configurations, rng), desc="whole-body eval", disable=not progress):
        poses = robot.body_poses(q)
        k = rng.integers(robot.K, size=points // 2)
        near = np.empty((points // 2, 3))
        for b in range(robot.K):
            sel = k == b
            if sel.any():
                s = robot.bodies_info[b].mesh.sample(int(sel.sum()), seed=int(rng.integers(2**31)))
                near[sel] = s @ poses[b][:3, :3].T + poses[b][:3, 3]
        near += rng.normal(size=near.shape) * rng.choice([0.001, 0.005, 0.02, 0.05], size=(len(near), 1))
        box = rng.uniform([-1.2, -1.2, -0.6], [1.2, 1.2, 1.6], size=(points - len(near), 3))
        P = np.vstack([near, box])
        truth = robot.exact_distance(q, P)
        errors.append(full.sdf(q, P) - truth)
        truths.append(truth)
    near_cm, far_cm = _band_rmse_cm(np.concatenate(errors), np.concatenate(truths))
    return {
        "wholebody_rmse_near_cm": near_cm,
        "wholebody_rmse_far_cm": far_cm,
        "wholebody_configurations": configurations,
        "wholebody_points_per_configuration": points,
    }


def evaluate_sdf(
    robot: Robot,
    model,
    train_settings: SdfDataSettings,
    test_points: int = 200_000,
    n_jobs: int = 2,
    progress: bool = True,
    configurations: int = 100,
) -> dict:
    """The JSON of ``planner eval sdf``: body averages, whole-robot figures, per-body table."""
    test = replace(train_settings, points_per_body=test_points, seed=train_settings.seed + 1000)
    out = evaluate_bodies(robot, model.net, test, n_jobs=n_jobs, progress=progress)
    out.update(evaluate_wholebody(robot, model, configurations=configurations, progress=progress))
    return out
