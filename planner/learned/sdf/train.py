"""Train the stacked link networks on CPU: weighted MSE, Adam, validation split, early stopping."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from tqdm.auto import tqdm

from ...robot.arm import Robot
from .network import LinkSDF


@dataclass(frozen=True)
class SdfTrainSettings:
    hidden: int = 64
    layers: int = 2
    activation: str = "relu"  # as in the paper; measured better than SiLU at equal time
    batch: int = 2048  # points per body per step
    lr: float = 3e-3
    lr_final: float = 2e-5  # cosine decay to this
    max_epochs: int = 400
    time_budget_s: float = 2400.0  # stops early when reached
    patience: int = 30  # epochs without validation improvement
    surface_weight: float = 4.0  # extra weight exp(-|d| / 5 cm) towards the surface
    validation_fraction: float = 0.02
    threads: int = 1  # measured: 2 threads spin-wait badly when the other core is busy
    seed: int = 0


def body_frames(robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-body bounding-sphere centres (K, 3), radii (K,) and input scales (K,), m."""
    centre = np.array([b.bounding_sphere[0] for b in robot.bodies_info])
    radius = np.array([b.bounding_sphere[1] for b in robot.bodies_info])
    return centre, radius, np.maximum(radius, 0.05)


def train(
    robot: Robot, data: dict[str, np.ndarray], settings: SdfTrainSettings, progress: bool = True
) -> tuple[LinkSDF, dict]:
    """Fit the networks; returns the best-on-validation model and a training log."""
    torch.manual_seed(settings.seed)
    torch.set_num_threads(settings.threads)
    points = torch.from_numpy(np.ascontiguousarray(data["points"]))
    target = torch.from_numpy(np.ascontiguousarray(data["distance"]))
    N = target.shape[1]
    gen = torch.Generator().manual_seed(settings.seed)
    perm = torch.randperm(N, generator=gen)
    n_val = max(1, int(N * settings.validation_fraction))
    val_idx, train_idx = perm[:n_val], perm[n_val:]
    Xv, Yv = points[:, val_idx], target[:, val_idx]
    Xt, Yt = points[:, train_idx], target[:, train_idx]
    Wt = 1.0 + settings.surface_weight * torch.exp(-Yt.abs() / 0.05)
    centre, radius, scale = body_frames(robot)
    net = LinkSDF(centre, radius, scale, settings.hidden, settings.layers, settings.activation, settings.seed)
    opt = torch.optim.Adam(net.parameters(), lr=settings.lr)
    steps_per_epoch = max(1, Xt.shape[1] // settings.batch)
    start = time.perf_counter()
    best, best_state, stale, history = math.inf, None, 0, []
    bar = tqdm(range(settings.max_epochs), desc="sdf train", disable=not progress)
    total_steps = settings.max_epochs * steps_per_epoch
    step = 0
    for epoch in bar:
        order = torch.randperm(Xt.shape[1], generator=gen)
        net.train()
        for s in range(steps_per_epoch):
            idx = order[s * settings.batch : (s + 1) * settings.batch]
            frac = min(1.0, max(step / total_steps, (time.perf_counter() - start) / settings.time_budget_s))
            lr = settings.lr_final + 0.5 * (settings.lr - settings.lr_final) * (1 + math.cos(math.pi * frac))
            for g in opt.param_groups:
                g["lr"] = lr
            pred = net(Xt[:, idx])
            loss = (Wt[:, idx] * (pred - Yt[:, idx]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            if s % 200 == 0:
                bar.set_postfix(step=s, loss_cm=f"{100 * float(loss.detach()) ** 0.5:.3f}", lr=f"{lr:.1e}")
        val = validation_rmse(net, Xv, Yv)
        history.append({"epoch": epoch, "val_rmse_cm": 100 * val, "lr": lr, "time_s": time.perf_counter() - start})
        bar.set_postfix(val_cm=f"{100 * val:.3f}", lr=f"{lr:.1e}")
        if val < best - 1e-7:
            best, stale = val, 0
            best_state = {k: v.clone() for k, v in net.state_dict().items()}
        else:
            stale += 1
        if stale >= settings.patience or time.perf_counter() - start > settings.time_budget_s:
            break
    if best_state is not None:
        net.load_state_dict(best_state)
    log = {
        "settings": asdict(settings),
        "epochs": len(history),
        "steps": step,
        "train_time_s": time.perf_counter() - start,
        "best_val_rmse_cm": 100 * best,
        "train_points_per_body": int(Xt.shape[1]),
        "validation_points_per_body": int(n_val),
    }
    return net, log


@torch.no_grad()
def validation_rmse(net: LinkSDF, X: torch.Tensor, Y: torch.Tensor, chunk: int = 20000) -> float:
    net.eval()
    err = torch.cat([net(X[:, i : i + chunk]) - Y[:, i : i + chunk] for i in range(0, X.shape[1], chunk)], dim=1)
    return float(err.pow(2).mean().sqrt())
