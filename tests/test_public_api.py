"""Every name the README and DESIGN use is importable from ``planner``, so docs and code cannot drift."""

import re
from pathlib import Path

import planner

README = Path(__file__).resolve().parents[1] / "README.md"


def test_all_names_exist():
    for name in planner.__all__:
        assert hasattr(planner, name), name


def test_readme_names_exist():
    used = set(re.findall(r"planner\.([A-Za-z_]\w*)", README.read_text()))
    modules = {
        "cli",
        "sdf",
        "bench",
        "reactive",
        "scene",
        "model",
        "robot",
        "geometry",
        "selfcollision",
        "symbolic",
        "trajopt",
        "verify",
        "seed",
        "result",
        "resources",
        "planning",
        "kinematics",
    }
    missing = sorted(n for n in used - modules if not hasattr(planner, n))
    assert not missing, f"README uses planner.{missing} which planner does not export"


def test_design_surface():
    robot = planner.Robot.load("panda")
    for attr in ("n", "lower", "upper", "bodies", "body_poses", "fk_casadi", "exact_distance", "in_self_collision"):
        assert hasattr(robot, attr)
    model = planner.load_model("panda")
    for attr in ("sdf", "distance", "distance_and_jacobian", "is_colliding", "casadi", "distance_batch"):
        assert hasattr(model, attr)
    assert issubclass(planner.InputError, planner.PlannerError)


def test_one_shared_robot_per_name_and_caches_the_caller_can_drop():
    from planner.learned.model import shared_model
    from planner.robot.arm import shared_robot

    robot = shared_robot("panda")
    assert shared_model("panda").robot is robot  # the planner, scenes, IK and models share one instance
    assert planner.load_problems(planner.resources.problems_dir() / "simple.yaml")[0].robot == "panda"
    planner.clear_caches()
    assert shared_robot("panda") is not robot  # dropped: the next call builds a new one
    assert shared_model("panda").robot is shared_robot("panda")


def test_planning_never_imports_torch_or_trimesh():
    """Torch is for training and the torch backend, trimesh for drawing, sampling meshes and data generation;
    loading the shipped model and planning on the CPU import neither (1.4 s and 0.3 s of a cold start)."""
    import subprocess
    import sys

    code = (
        "import sys, planner\n"
        "p = planner.load_problems('problems/simple.yaml')[1]\n"
        "r = planner.solve(p.start, p.goal, robot=p.robot, scene=p.scene)\n"
        "assert r.success, r.message\n"
        "print('torch' in sys.modules, 'trimesh' in sys.modules)\n"
    )
    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "False False"
