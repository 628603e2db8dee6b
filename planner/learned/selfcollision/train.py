"""Training the self-collision SVM: the successive-halving grid search, the final fit, mu, sigma, P(s) and the
verdict threshold, with the record of it all in the model's metadata."""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np

from ...errors import ModelError
from ...robot.arm import Robot
from .data import make_dataset
from .features import normalise
from .model import SelfCollisionModel, penalty_coefficients
from .settings import COLLIDING, FREE, SPLITS, SelfCollisionSettings
from .verdict import caught_threshold, rates, verdict_table


def _fit(x: np.ndarray, y: np.ndarray, C: float, gamma: float, weight: float):
    from sklearn.svm import SVC

    return SVC(kernel="rbf", C=C, gamma=gamma, class_weight={COLLIDING: weight, FREE: 1.0}, cache_size=2000).fit(x, y)


def _from_svc(svc, robot: Robot, mode: str, metadata: dict | None = None) -> SelfCollisionModel:
    """A model with the SVM's arrays and placeholder statistics (mu 0, sigma 1, threshold 0)."""
    k, b0 = penalty_coefficients(0.0, 1.0)
    return SelfCollisionModel(
        robot.name,
        robot.fingerprint,
        svc.support_vectors_,
        svc.dual_coef_[0],
        float(svc.intercept_[0]),
        float(svc.gamma),
        robot.lower,
        robot.upper,
        mode,
        0.0,
        1.0,
        k,
        b0,
        0.0,
        metadata or {},
        robot.continuous,
    )


def search(
    robot: Robot, data: dict[str, np.ndarray], settings: SelfCollisionSettings, progress: bool = True
) -> list[dict]:
    """Successive-halving grid search on growing training subsets, scored on the validation set.

    Stage i fits the surviving kernels on the first ``search_train[i]`` configurations of one shuffle of
    the training set (boundary samples included); the best ``search_keep`` go on to the next stage. Rows
    of every stage are returned, last stage first, best first within a stage: ``rows[0]`` is the choice.
    Ranking: validation accuracy at S = 0, then fewer support vectors; the verdict threshold is calibrated
    afterwards. Kept at the ``target_caught`` threshold is listed but not ranked on, and small subsets
    cannot tell gamma 0.5 from 1 (Panda, 30 k: accuracy equal to 1e-5), yet on the full set gamma 1 keeps
    0.939 against 0.919 at 0.99 caught: hence the larger last stage.
    [0, 1] coordinates with gamma g are the same kernel as [-1, 1] with g / 4: such duplicates are fitted once.
    """
    s = settings
    order = np.random.default_rng([s.seed, SPLITS["search"]]).permutation(len(data["train_y"]))
    grid = [(m, C, g, w) for m in s.norm_modes for C in s.Cs for g in s.gammas for w in s.colliding_weights]
    survivors = {}  # effective kernel -> its first grid point
    for point in grid:
        mode, C, gamma, weight = point
        survivors.setdefault((C, gamma / 4 if mode == "unit" else gamma, weight), point)
    duplicates = [(p, (p[1], p[2] / 4 if p[0] == "unit" else p[2], p[3])) for p in grid if p not in survivors.values()]
    stages = []
    from tqdm.auto import tqdm

    for stage, size in enumerate(s.search_train):
        pick = order[:size]
        rows = {}
        for key, (mode, C, gamma, weight) in tqdm(
            survivors.items(), desc=f"SVM search {stage + 1}/{len(s.search_train)}", disable=not progress
        ):
            t0 = time.perf_counter()
            x = normalise(data["train_q"][pick], robot.lower, robot.upper, mode, robot.continuous)
            model = _from_svc(_fit(x, data["train_y"][pick], C, gamma, weight), robot, mode)
            fit_s = time.perf_counter() - t0
            scores, y = model.score(data["validation_q"]), data["validation_y"]
            rows[key] = {
                "stage": stage + 1,
                "train_size": len(pick),
                "norm_mode": mode,
                "C": C,
                "gamma": gamma,
                "colliding_weight": weight,
                "support_vectors": len(model.dual_coef),
                "fit_s": round(fit_s, 2),
                **{f"val_{k}_S0": v for k, v in rates(scores, y, 0.0).items() if k != "threshold"},
            }
            if s.target_caught is not None:
                t = caught_threshold(scores, y, s.target_caught)
                rows[key] |= {"val_threshold_at_target": t, "val_kept_at_target": rates(scores, y, t)["kept"]}
        if stage == 0:  # the same kernel in the other coordinates: the same result, listed for the record
            for point, key in duplicates:
                rows[point] = rows[key] | dict(zip(("norm_mode", "C", "gamma", "colliding_weight"), point))
        ranked = sorted(rows.items(), key=lambda item: (-item[1]["val_accuracy_S0"], item[1]["support_vectors"]))
        stages.append([row for _, row in ranked])
        best = [key for key, _ in ranked if key in survivors][: s.search_keep]
        survivors = {key: survivors[key] for key in best}
    return [row for rows in reversed(stages) for row in rows]


def _check_both_classes(robot: Robot, data: dict[str, np.ndarray]) -> None:
    """A ``ModelError`` naming the robot unless its training set holds free and colliding configurations (an SVM
    needs both: a robot in self-collision everywhere lacks an SRDF's allowed pairs; one never in it needs no SVM)."""
    y, pairs = data["train_y"], robot.geometry.num_self_pairs
    if np.all(y == COLLIDING):
        raise ModelError(
            f"all {len(y)} training configurations of '{robot.name}' are in self-collision ({pairs} pairs checked, "
            f"SRDF: {robot.srdf_path}): its meshes overlap everywhere; give an SRDF that allows the touching pairs"
        )
    if np.all(y == FREE):
        raise ModelError(
            f"none of the {len(y)} training configurations of '{robot.name}' is in self-collision ({pairs} pairs "
            "checked): nothing for an SVM to learn; sample more (SelfCollisionSettings) or use the SDF alone "
            '(sdf.json "selfcollision": false; the exact check still judges every path)'
        )


def train_selfcollision(
    robot: Robot, settings: SelfCollisionSettings | None = None, progress: bool = True
) -> SelfCollisionModel:
    """Data, grid search, final fit on the whole training set, score statistics, P(s) and the table."""
    s = settings or SelfCollisionSettings()
    t_start = time.perf_counter()
    data = make_dataset(robot, s, progress)
    _check_both_classes(robot, data)
    t_data = time.perf_counter()
    table = search(robot, data, s, progress)
    best = table[0]
    t_search = time.perf_counter()
    x = normalise(data["train_q"], robot.lower, robot.upper, best["norm_mode"], robot.continuous)
    model = _from_svc(
        _fit(x, data["train_y"], best["C"], best["gamma"], best["colliding_weight"]), robot, best["norm_mode"]
    )
    t_fit = time.perf_counter()
    val_s, val_y = model.score(data["validation_q"]), data["validation_y"]
    wrong = np.where(val_s < 0, COLLIDING, FREE) != val_y
    if wrong.sum() < 2:
        raise ModelError(f"only {int(wrong.sum())} misclassified validation configurations: cannot set mu, sigma")
    model.mu, model.sigma = float(val_s[wrong].mean()), float(val_s[wrong].std())
    model.k, model.b0 = penalty_coefficients(model.mu, model.sigma)
    if s.target_caught is None:
        model.threshold, rule = model.mu - model.sigma, "S < mu - sigma (paper)"
    else:
        model.threshold = caught_threshold(val_s, val_y, s.target_caught)
        paper = rates(val_s, val_y, model.mu - model.sigma)["caught"]
        rule = (
            f"S < t, t chosen on the validation set so that {s.target_caught} of its colliding configurations "
            f"fall below it (the paper's mu - sigma = {model.mu - model.sigma:.4g} catches {paper:.3f} of them)"
        )
    accuracy = {
        "train": verdict_table(model.score(data["train_q"]), data["train_y"], model),
        "validation": verdict_table(val_s, val_y, model),
        "test": verdict_table(model.score(data["test_q"]), data["test_y"], model),
    }
    model.metadata = {
        "kind": "rbf-svm self-collision score, positive = free",
        "settings": asdict(s),
        "seed": s.seed,
        "data": {
            "train_uniform": int(np.sum(~data["train_boundary"])),
            "train_boundary": int(data["train_boundary"].sum()),
            "train_colliding": int(np.sum(data["train_y"] == COLLIDING)),
            "validation": len(val_y),
            "test": len(data["test_y"]),
            "labels": "exact check over the SRDF pairs (Pinocchio + coal)",
            "validation_and_test": "plain uniform within the joint limits, independent rng streams",
        },
        "hyperparameters": {k: best[k] for k in ("norm_mode", "C", "gamma", "colliding_weight")},
        "search": table,
        "search_rule": f"successive halving: the grid fitted on {s.search_train[0]} training configurations, the "
        f"best {s.search_keep} kernels again on the next subset sizes {list(s.search_train[1:])}; ranked by "
        "validation accuracy at S = 0 (then fewer support vectors); the best refitted on the whole training set. "
        "[0, 1] coordinates with gamma g are the [-1, 1] kernel with gamma g / 4: fitted once, listed twice",
        "statistics": {
            "mu": model.mu,
            "sigma": model.sigma,
            "k": model.k,
            "b0": model.b0,
            "threshold": model.threshold,
            "P_at_threshold": float(model.penalty(model.threshold)),
        },
        "threshold_rule": rule,
        "accuracy": accuracy,
        "timing_s": {
            "data": round(t_data - t_start, 1),
            "search": round(t_search - t_data, 1),
            "fit": round(t_fit - t_search, 1),
            "total": round(time.perf_counter() - t_start, 1),
        },
        "score": "S(q) = sum_i dual_coef_i exp(-gamma ||x(q) - x_i||^2) + intercept; x = 2 (q - norm_lower) / "
        "(norm_upper - norm_lower) - 1 (symmetric) or (q - norm_lower) / (norm_upper - norm_lower) (unit); a periodic "
        "(continuous) joint: (cos q, sin q) (symmetric) or (1 + cos q, 1 + sin q) / 2 (unit)",
    }
    return model
