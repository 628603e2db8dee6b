"""Generate problems/simple.yaml (3 obstacles) and problems/complex.yaml (10 obstacles), 50 start/goal pairs each.

The paper's benchmark scenes, rebuilt: obstacles sit in front of the Panda where its arm sweeps. Starts and goals
are uniform within the joint limits shrunk by 5 % at each end, have exact obstacle clearance >= 3 cm, are free of
self-collision, and their end-effector positions are >= 0.3 m apart. The straight joint-space line from start
to goal hits an obstacle for at least 60 % of the pairs (checked at 50 evenly spaced configurations), so the
problems need planning. Numbers are rounded to 4 decimals before they are checked, so the file is what passed.

Run from the repository root: ``python problems/make_problems.py`` (deterministic; about a minute).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from planner.geometry import Obstacle
from planner.scene import Problem, Scene, save_problems
from scipy.spatial.transform import Rotation

from planner.robot import Robot

SEED = 20250101
PAIRS = 50
MAX_STRAIGHT_FREE = 20  # at most this many pairs whose straight line is collision-free
CLEARANCE = 0.03  # m, start and goal
MIN_EE_DISTANCE = 0.3  # m between start and goal tool positions
SHRINK = 0.05  # fraction of each joint's range kept away from both limits
LINE_CHECKS = 50
DENSITY = 2000.0  # points per m^2 of obstacle surface
DECIMALS = 4
HERE = Path(__file__).resolve().parent
X_AXIS_90 = [0.7071, 0.0, 0.0, 0.7071]  # quaternion [x, y, z, w]: a cylinder lying along the y axis


def obstacle(name: str, kind: str, size: list[float], position: list[float], orientation=(0, 0, 0, 1)) -> Obstacle:
    """A primitive at position (m) with orientation a quaternion [x, y, z, w]."""
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(orientation).as_matrix()
    pose[:3, 3] = position
    return Obstacle(kind, tuple(size), pose, name)


SCENES = {
    "simple": [
        obstacle("ball_left", "sphere", [0.1], [0.45, 0.25, 0.45]),
        obstacle("ball_right", "sphere", [0.1], [0.4, -0.3, 0.3]),
        obstacle("block", "box", [0.16, 0.16, 0.16], [0.5, 0.0, 0.15]),
    ],
    "complex": [
        obstacle("table", "box", [0.6, 1.4, 0.04], [0.6, 0.0, -0.03]),  # top at z = -0.01, in front of link0
        obstacle("post_left", "cylinder", [0.6, 0.03], [0.45, 0.35, 0.29]),
        obstacle("post_right", "cylinder", [0.6, 0.03], [0.45, -0.35, 0.29]),
        obstacle("bar", "cylinder", [0.5, 0.025], [0.45, 0.0, 0.82], X_AXIS_90),
        obstacle("ball_front", "sphere", [0.08], [0.55, 0.05, 0.5]),
        obstacle("ball_low", "sphere", [0.07], [0.35, 0.18, 0.18]),
        obstacle("ball_back", "sphere", [0.08], [-0.3, 0.35, 0.45]),
        obstacle("crate", "box", [0.15, 0.15, 0.15], [0.5, -0.15, 0.08]),
        obstacle("shelf", "box", [0.3, 0.2, 0.02], [0.05, 0.5, 0.55]),
        obstacle("cabinet", "box", [0.2, 0.2, 0.3], [-0.35, -0.35, 0.15]),
    ],
}


def valid(robot: Robot, scene: Scene, q: np.ndarray) -> bool:
    """Clear of obstacles by CLEARANCE and free of self-collision (exact geometry)."""
    return scene.clearance(robot, q) >= CLEARANCE and not robot.in_self_collision(q)


def straight_line_collides(robot: Robot, scene: Scene, start: np.ndarray, goal: np.ndarray) -> bool:
    """Whether any of LINE_CHECKS configurations on the joint-space segment touches an obstacle."""
    return any(scene.clearance(robot, start + s * (goal - start)) < 0 for s in np.linspace(0, 1, LINE_CHECKS))


def make_pairs(
    robot: Robot, scene: Scene, rng: np.random.Generator, pairs: int = PAIRS, max_free: int = MAX_STRAIGHT_FREE
) -> tuple[list[Problem], int, int]:
    """``pairs`` problems, the number whose straight line collides, and the number of candidate pairs drawn."""
    margin = SHRINK * (robot.upper - robot.lower)
    lower, upper = robot.lower + margin, robot.upper - margin

    def sample() -> np.ndarray:
        while True:
            q = np.round(rng.uniform(lower, upper), DECIMALS)
            if valid(robot, scene, q):
                return q

    problems, colliding, drawn = [], 0, 0
    while len(problems) < pairs:
        start, goal = sample(), sample()
        drawn += 1
        if np.linalg.norm(robot.frame_pose(start)[:3, 3] - robot.frame_pose(goal)[:3, 3]) < MIN_EE_DISTANCE:
            continue
        hits = straight_line_collides(robot, scene, start, goal)
        if not hits and len(problems) - colliding >= max_free:
            continue
        colliding += hits
        problems.append(Problem(f"{scene.name}/p{len(problems):02d}", scene, start, goal, robot.name, "", DENSITY))
    return problems, colliding, drawn


# A shelf scene for the second robot (the UR5, joint-limited model): a table, a two-board shelf, a box.
UR5_SCENES = {
    "ur5_shelf": [
        obstacle("table", "box", [0.8, 1.2, 0.04], [0.55, 0.0, -0.05]),
        obstacle("shelf_board_low", "box", [0.3, 0.8, 0.02], [0.65, 0.0, 0.25]),
        obstacle("shelf_board_high", "box", [0.3, 0.8, 0.02], [0.65, 0.0, 0.6]),
        obstacle("shelf_side_left", "box", [0.3, 0.02, 0.65], [0.65, 0.41, 0.3]),
        obstacle("shelf_side_right", "box", [0.3, 0.02, 0.65], [0.65, -0.41, 0.3]),
        obstacle("crate", "box", [0.15, 0.2, 0.15], [0.3, -0.45, 0.05]),
    ],
}
UR5_PAIRS = 10


def main() -> None:
    runs = [("panda", SCENES, SEED, PAIRS, MAX_STRAIGHT_FREE), ("ur5", UR5_SCENES, SEED + 1, UR5_PAIRS, 4)]
    for robot_name, scenes, seed, pairs, max_free in runs:
        robot = Robot.load(robot_name)
        rng = np.random.default_rng(seed)
        for name, obstacles in scenes.items():
            write_scene(robot, Scene(obstacles, name), rng, pairs, max_free)


def write_scene(robot: Robot, scene: Scene, rng: np.random.Generator, pairs: int, max_free: int) -> None:
    """Draw the pairs for one scene and write problems/<scene>.yaml."""
    problems, colliding, drawn = make_pairs(robot, scene, rng, pairs, max_free)
    label = {"panda": "Franka Panda", "ur5": "UR5 (joint-limited)"}.get(robot.name, robot.name)
    comment = (
        f"{scene.name}: {len(scene.obstacles)} obstacles, {len(problems)} start/goal pairs for the {label}.\n"
        f"Generated by problems/make_problems.py (seed {SEED}); format: problems/README.md.\n"
        f"Start/goal: within the joint limits shrunk {SHRINK:.0%}, obstacle clearance >= {CLEARANCE} m, "
        f"no self-collision, tool positions >= {MIN_EE_DISTANCE} m apart.\n"
        f"The straight joint-space line collides for {colliding} of {len(problems)} pairs "
        f"({drawn} candidate pairs drawn)."
    )
    save_problems(HERE / f"{scene.name}.yaml", problems, decimals=DECIMALS, comment=comment)
    print(f"{scene.name}: {colliding}/{len(problems)} straight lines collide, {drawn} pairs drawn")


if __name__ == "__main__":
    main()
