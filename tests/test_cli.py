"""The command line as a user runs it."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from planner.tools.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


def run(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "planner.tools.cli", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


def test_every_command_has_help():
    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    assert {"demo", "plan", "train", "eval", "reconstruct", "bench", "react", "view", "ik"} <= set(commands)
    for name in commands:
        out = run(name, "--help")
        assert out.returncode == 0 and "usage" in out.stdout


def test_plan_command_writes_plan(tmp_path):
    out = run("plan", "problems/simple.yaml", "--index", "2", "--out", str(tmp_path / "plan.json"))
    assert out.returncode == 0, out.stderr
    data = json.loads((tmp_path / "plan.json").read_text())
    assert data["success"] and data["status"] == "success"


def test_plan_command_reports_bad_input(tmp_path):
    out = run("plan", str(tmp_path / "missing.yaml"))
    assert out.returncode == 2 and "error" in out.stderr and "missing.yaml" in out.stderr
    out = run("plan", "--scene", "x.yaml")
    assert out.returncode == 2 and "--request" in out.stderr


@pytest.mark.parametrize("what", ["sdf"])
def test_eval_rejects_unknown_robot(what):
    out = run("eval", what, "--robot", "nosuchrobot")
    assert out.returncode == 2 and "available" in out.stderr


def test_demo_plans_and_writes_verified_plans(tmp_path):
    """The README's main command: plans bundled problems and writes each verified plan."""
    out = run("demo", "--count", "2", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "2/2 exact-verified" in out.stdout
    plans = sorted(tmp_path.glob("*.json"))
    assert len(plans) == 2 and all(json.loads(p.read_text())["success"] for p in plans)


def test_plan_json_summary(tmp_path):
    out = run(
        "plan",
        "problems/simple.yaml",
        "--index",
        "1",
        "--out",
        str(tmp_path / "p.json"),
        "--json",
        str(tmp_path / "s.json"),
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["success"] == 1.0 and len(summary["rows"]) == 1 and summary["rows"][0]["status"] == "success"
    assert summary["time_median_s"] > 0 and "cpu" in summary["machine"]


def test_plan_from_a_cloud_file_and_a_moveit_request(tmp_path):
    import planner
    from planner.bench.cloud import rig_cloud
    from planner.world.scene import load_mbm_family, mbm_root

    problem = load_mbm_family("box_panda")[1]
    cloud_path = tmp_path / "cloud.pcd"
    planner.save_cloud(rig_cloud(problem, seed=0), cloud_path)
    request = mbm_root() / "box_panda" / "request0002.yaml"
    out = run("plan", "--cloud", str(cloud_path), "--request", str(request), "--out", str(tmp_path / "p.json"))
    assert out.returncode == 0, out.stdout + out.stderr
    plan = json.loads((tmp_path / "p.json").read_text())
    assert plan["success"] and plan["status"] == "success"
    judge = planner.PathChecker(planner.Robot.load("panda"), problem.scene.obstacles)
    assert judge.verify([p["positions"] for p in plan["points"]]).ok  # clear of the true primitives
    broken = tmp_path / "broken.pcd"
    broken.write_bytes(cloud_path.read_bytes()[:200])
    out = run("plan", "--cloud", str(broken), "--request", str(request), "--out", str(tmp_path / "q.json"))
    assert out.returncode != 0 and "broken.pcd" in out.stderr and "Traceback" not in out.stderr


def test_module_entry_point_and_options_after_the_subcommand():
    out = subprocess.run([sys.executable, "-m", "planner", "--help"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0 and "usage: planner" in out.stdout
    args = build_parser().parse_args(["demo", "--threads", "2", "--log-level", "info"])
    assert args.threads == 2 and args.log_level == "info"
    assert build_parser().parse_args(["demo"]).threads == 1
    bad = run("demo", "--threads", "0")
    assert bad.returncode == 2 and "--threads must be >= 1" in bad.stderr


def test_train_an_arm_from_its_urdf_and_srdf(tmp_path):
    """Unitree's Z1 from example-robot-data: a URDF path and its SRDF on the command line, a tiny SDF budget."""
    from planner.resources import example_robot_data_share

    robots = example_robot_data_share() / "example-robot-data" / "robots" / "z1_description"
    out = tmp_path / "z1"
    r = run(
        "train", "sdf", "--robot", str(robots / "urdf" / "z1.urdf"), "--srdf", str(robots / "srdf" / "z1.srdf"),
        "--points", "2000", "--epochs", "1", "--time-budget", "5", "--jobs", "1", "--out", str(out),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "sdf.json").read_text())
    assert meta["robot"] == "z1" and "gripperStator" in meta["bodies"]
    bad = run("train", "sdf", "--robot", "panda", "--srdf", str(robots / "srdf" / "z1.srdf"))
    assert bad.returncode == 2 and "--srdf is for a --robot given as a URDF path" in bad.stderr


def test_plan_holding_an_object_with_a_straight_approach(tmp_path):
    out = run(
        "plan",
        "problems/simple.yaml",
        "--index",
        "0",
        "--attach",
        "box:0.04,0.04,0.08",
        "--approach",
        "0.05",
        "--out",
        str(tmp_path / "held.json"),
    )
    assert out.returncode == 0, out.stdout + out.stderr
    plan = json.loads((tmp_path / "held.json").read_text())
    assert plan["success"] and plan["info"]["attached"][0]["shape"] == {"kind": "box", "size": [0.04, 0.04, 0.08]}
    assert plan["info"]["stages"] == ["plan", "approach"] and len(plan["info"]["attached"][0]["T_link_object"]) == 4
    out = run("plan", "problems/simple.yaml", "--index", "0", "--upright", "30", "--out", str(tmp_path / "u.json"))
    assert out.returncode == 1 and "invalid_goal" in out.stdout and "upright" in out.stdout  # its goal tilts 35 deg
    for bad, says in (("box:0.04,-1,0.08", "positive sizes"), ("box:0.04@panda_link99", "one of the robot's bodies")):
        out = run("plan", "problems/simple.yaml", "--index", "0", "--attach", bad, "--out", str(tmp_path / "x.json"))
        assert out.returncode == 2 and says in out.stderr and "Traceback" not in out.stderr
