"""docs/generated_scenes.png: generated MotionBenchMaker-style scenes with the robot at each goal grasp, two problems
per family, drawn offscreen the way ``planner view --png`` draws (``planner.tools.render``: the robot's collision
meshes and the obstacles, shaded by a fixed light), each seen from behind the robot towards the target (green).

    OMP_NUM_THREADS=1 .venv/bin/python docs/generated_scenes.py [--seed 0] [--per-family 2] [--out F]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from planner.bench import generate as gen
from planner.bench.manipulation import grasp_target
from planner.files import save_figure
from planner.robot.arm import shared_robot
from planner.tools.render import OBSTACLE_COLOR, ROBOT_COLOR, _robot_triangles, _shaded

TARGET_COLOR = (60, 170, 90)
TILE = (3.0, 2.6)  # inches per scene at 100 dpi
HALF = 0.55  # m: half the shown cube, centred between the base and the target


def draw(ax, robot, problem) -> None:
    """The scene, the target in green and the robot at the goal, seen from behind the robot."""
    target = grasp_target(problem, robot)
    parts = [(_robot_triangles(robot, problem.goal), ROBOT_COLOR)]
    for o in problem.scene.obstacles:
        mesh = o.mesh()
        parts.append((mesh.vertices[mesh.faces], TARGET_COLOR if o.name == target else OBSTACLE_COLOR))
    triangles = np.concatenate([t for t, _ in parts])
    colors = np.concatenate([_shaded(t, rgb, 1.0) for t, rgb in parts])
    ax.add_collection3d(Poly3DCollection(triangles, facecolors=colors, linewidths=0))
    goal = next(o for o in problem.scene.obstacles if o.name == target).pose[:3, 3]
    centre = 0.5 * (goal + np.array([0.0, 0.0, 0.3]))
    ax.set(xlim=(centre[0] - HALF, centre[0] + HALF), ylim=(centre[1] - HALF, centre[1] + HALF))
    ax.set(zlim=(centre[2] - HALF, centre[2] + HALF))
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=25, azim=math.degrees(math.atan2(goal[1], goal[0])) + 180 + 35)
    ax.set_axis_off()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--per-family", type=int, default=2)
    parser.add_argument("--out", default=str(Path(__file__).with_name("generated_scenes.png")))
    args = parser.parse_args()
    robot = shared_robot("panda")
    rows, cols = len(gen.FAMILIES), args.per_family
    fig = Figure(figsize=(cols * TILE[0], rows * TILE[1]), dpi=100)
    FigureCanvasAgg(fig)
    for r, family in enumerate(gen.FAMILIES):
        for c, problem in enumerate(gen.generate_problems(family, args.per_family, args.seed)):
            ax = fig.add_subplot(rows, cols, r * cols + c + 1, projection="3d", computed_zorder=False)
            draw(ax, robot, problem)
            ax.set_title(f"{family}, seed {args.seed}, problem {c + 1}", fontsize=8, pad=0)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.985, wspace=0, hspace=0.08)
    save_figure(fig, args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
