"""The ``planner`` command: demo, plan, train, eval, reconstruct, react, bench, export."""

from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import logging
import os
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from ..errors import InputError, PlannerError
from ..learned.sdf.activations import ACTIVATIONS

CLOUD_SOURCES = "primitives,surface2k,surface20k,rig"  # ``bench cloud``'s default --sources
TORCH_COMMANDS = {"train", "eval", "reconstruct", "bench", "react"}  # the others plan without importing torch


def _threads(n: int, command: str = "") -> None:
    """Thread counts for numpy's BLAS (idle BLAS threads spin and steal the other core) and, for the commands
    that use it, torch (importing torch costs 1.4 s: ``plan``, ``demo``, ``ik`` and ``view`` never do)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(n)
    os.environ.setdefault("OMP_NUM_THREADS", str(n))
    if command in TORCH_COMMANDS or "torch" in sys.modules:
        import torch

        torch.set_num_threads(n)


def _write_json(data: dict, path: str | None) -> None:
    """``data`` as indented JSON to ``path`` (atomically: a failed write leaves an old file as it was), or to
    stdout when no path is given."""
    from ..files import write_json

    if path:
        write_json(path, data)
        print(f"wrote {path}")
    else:
        print(json.dumps(data, indent=2))


PLAN_SUFFIXES = (".json", ".csv", ".npz")


def _check_output(path: str | None, option: str, suffixes: tuple[str, ...] = (), folder: bool = False) -> Path | None:
    """``path`` (None passes) checked before any work is done: it has one of ``suffixes`` (when given), is not an
    existing folder (``folder``: is not an existing file), and its folder exists or can be created and takes a
    new file; an ``InputError`` naming ``option``, what was given and what is valid otherwise."""
    if path is None:
        return None
    path = Path(path)
    if folder:
        if path.exists() and not path.is_dir():
            raise InputError(f"{option} '{path}' is an existing file; give a folder (existing or to be created)")
        _check_folder(path, option, path)
        return path
    valid = ", ".join(suffixes)
    if suffixes and path.suffix.lower() not in suffixes:
        given = f"the suffix '{path.suffix}'" if path.suffix else "no suffix"
        raise InputError(f"{option} '{path}' has {given}; valid: {valid}")
    if path.is_dir():
        ending = f" ending in {valid}" if valid else ""
        raise InputError(f"{option} '{path}' is an existing folder; give a file name{ending}")
    _check_folder(path.parent, option, path)
    return path


def _check_folder(folder: Path, option: str, target: Path) -> None:
    """The nearest existing ancestor of ``folder`` is a folder that takes a new file (probed: a temporary file
    is made and removed there), else an ``InputError``."""
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"cannot write {option} '{target}': '{existing}' is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".planner-write-check.", dir=existing)
    except OSError as exc:
        message = f"cannot write {option} '{target}': folder '{existing}' takes no new file ({exc.strerror})"
        raise InputError(message) from exc
    os.close(fd)
    os.unlink(probe)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _print_result(name: str, r) -> None:
    t = r.timings
    clearance = f"{1e3 * r.min_clearance:6.1f} mm" if np.isfinite(r.min_clearance) else "      -  "
    print(
        f"{name:28s} {r.status:20s} clearance {clearance}  cost {r.cost:7.3f}  "
        f"seed {t.get('seed', 0):5.2f}s  optimise {t.get('optimise', 0):5.2f}s  verify {t.get('verify', 0):5.2f}s  "
        f"total {t.get('total', 0):5.2f}s  {r.info.get('source', '')}"
    )


def cmd_demo(args) -> int:
    from ..planning.solver import solve
    from ..resources import problems_dir
    from ..world.scene import load_problems

    out = _check_output(args.out, "--out", folder=True)
    if args.count < 1:
        raise InputError(f"--count must be >= 1 (the bundled simple scene has 50 problems); got {args.count}")
    problems = load_problems(problems_dir() / "simple.yaml")[: args.count]
    print(
        f"planner demo: {len(problems)} problems of the bundled simple scene (3 obstacles), Panda, "
        "learned model + IPOPT, every path judged by the exact geometry"
    )
    ok = 0
    for p in problems:
        r = solve(p.start, p.goal, robot=p.robot, scene=p.scene)
        _print_result(p.name, r)
        ok += r.success
        if r.success:
            r.save(out / f"{p.name.replace('/', '_')}.json")
    print(f"{ok}/{len(problems)} exact-verified; plans written to {out}/")
    return 0 if ok == len(problems) else 1


def _robot_arg(args):
    """The robot of ``--robot`` (a name, or a URDF path with ``--srdf`` or the SRDF beside it)."""
    from ..robot.arm import ROBOTS, Robot, shared_robot

    srdf = getattr(args, "srdf", None)
    if srdf is None:
        return shared_robot(args.robot)
    if args.robot in ROBOTS:
        raise InputError(f"--srdf is for a --robot given as a URDF path; '{args.robot}' brings its own SRDF")
    return Robot.load(args.robot, srdf)


def _robot_of(name: str):
    from ..robot.arm import shared_robot

    return shared_robot(name)


def _plan_task(start, goal, cloud, robot: str, scene, options, task=None):
    """One problem of ``planner plan`` (a task: on a Dask worker or here; the model is loaded once per process).
    ``task``: (attach specs, upright degrees or None, approach m or None, retreat m or None) from the command line."""
    from ..planning.solver import solve

    if task is None:
        return solve(start, goal, cloud, robot=robot, scene=scene, options=options)
    from ..planning.cartesian import Approach, Retreat
    from ..planning.constraints import Orientation

    specs, upright, approach, retreat = task
    rob = _robot_of(robot)
    attached = [parse_attach(spec, rob) for spec in specs]
    constraints = ()
    if upright is not None:  # the tool axis that points up at the start stays within the tolerance of up
        axis = rob.frame_pose(np.asarray(start, float))[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        constraints = (Orientation(axis, (0.0, 0.0, 1.0), np.radians(upright), name="upright"),)
    return solve(
        start,
        goal,
        cloud,
        robot=robot,
        scene=scene,
        options=options,
        attached=attached,
        constraints=constraints,
        approach=None if approach is None else Approach(approach),
        retreat=None if retreat is None else Retreat(retreat),
    )


def parse_attach(spec: str, robot):
    """``KIND:SIZES[@LINK][+X,Y,Z]`` as a ``planner.Attached``: KIND box (x,y,z), cylinder (height,radius), sphere
    (r) in m, or ``mesh:FILE``; LINK a robot body (default the tool's, ``panda_hand``); X,Y,Z the object's centre
    in the link frame (default the tool point), axes as the tool's."""
    from ..robot.held import holding_link
    from ..world.attached import Attached

    text = spec
    offset = None
    if "+" in text:
        text, _, rest = text.rpartition("+")
        try:
            offset = np.array([float(v) for v in rest.split(",")])
        except ValueError:
            offset = None
        if offset is None or offset.shape != (3,):
            raise InputError(f"--attach {spec!r}: the offset after '+' must be X,Y,Z in m")
    text, _, link = text.partition("@")
    kind, _, sizes = text.partition(":")
    if kind not in ("box", "cylinder", "sphere", "mesh") or not sizes:
        raise InputError(f"--attach {spec!r}: give KIND:SIZES[@LINK][+X,Y,Z], KIND box, cylinder, sphere or mesh:FILE")
    link = holding_link(robot, link or None)
    T_link_tool = np.linalg.inv(robot.frame_pose(np.zeros(robot.n), link)) @ robot.frame_pose(np.zeros(robot.n))
    if offset is not None:
        T_link_tool[:3, 3] = offset
    if kind == "mesh":
        shape = sizes
    else:
        try:
            shape = (kind, tuple(float(v) for v in sizes.split(",")))
        except ValueError as exc:
            raise InputError(f"--attach {spec!r}: sizes must be numbers in m, comma-separated") from exc
    return Attached(shape, link, T_link_tool, name=f"held_{kind}")


def cmd_plan(args) -> int:
    from .. import parallel
    from ..planning.cloudsettings import CloudSettings
    from ..planning.solver import PlanOptions
    from ..world.scene import Problem, Scene, load_any, load_mbm_problem, load_mbm_request, pick_index
    from ..world.surface import SurfaceSettings

    # every output path is checked before anything is loaded or planned
    out = _check_output(args.out, "--out", PLAN_SUFFIXES)
    _check_output(args.json, "--json", (".json",))
    _check_output(args.plot, "--plot", (".png",))
    if args.json and Path(args.json).resolve() == out.resolve():
        raise InputError(f"--json '{args.json}' is the --out file too; give the summary its own file")
    bag_out = _check_output(args.bag_out, "--bag-out", folder=True)
    if bag_out is not None and bag_out.exists():
        raise InputError(f"--bag-out '{bag_out}' exists: a bag is never overwritten; give a new folder")
    if args.bag and args.cloud:
        raise InputError("give --cloud FILE or --bag BAG --cloud-topic T, not both")
    depth = bool(args.depth_topic or args.info_topic)
    from_cloud, from_depth = bool(args.cloud_topic) and not depth, bool(args.depth_topic and args.info_topic)
    if args.bag and not (args.base_frame and (from_cloud or (from_depth and not args.cloud_topic))):
        raise InputError(
            "--bag needs --base-frame (the robot's) and either --cloud-topic (sensor_msgs/PointCloud2) or "
            "--depth-topic (sensor_msgs/Image, or a compressedDepth CompressedImage) with --info-topic "
            "(sensor_msgs/CameraInfo)"
        )
    cloud = None
    if args.bag:
        from ..world.bags import read_bag_cloud, read_bag_view

        frame = dict(base_frame=args.base_frame, index=args.bag_message)
        if depth:  # the view: its pixels with a return are the cloud, its pixel grid the certificate's surface
            cloud = read_bag_view(args.bag, args.depth_topic, args.info_topic, **frame)
            points = int(cloud.valid.sum())
        else:
            cloud = read_bag_cloud(args.bag, args.cloud_topic, **frame)
            points = len(cloud)
        topic = args.depth_topic or args.cloud_topic
        print(f"cloud {args.bag} {topic} [{args.bag_message}]: {points} points in {args.base_frame}")
    if args.cloud:
        from ..validate import WORKSPACE_BOUND_M
        from ..world.cloudio import load_cloud_with_stats

        cloud, stats = load_cloud_with_stats(args.cloud)
        print(
            f"cloud {args.cloud}: {stats['points']} points ({stats['dropped_nonfinite']} non-finite, "
            f"{stats['dropped_far']} beyond {WORKSPACE_BOUND_M:g} m dropped)"
        )
    from ..planning.timing import TimingOptions

    timing = TimingOptions(
        rate=args.rate, vel_scale=args.vel_scale, acc_scale=args.acc_scale, smooth=not args.stop_at_waypoints
    )
    surface = None if args.certificate == "points" else SurfaceSettings(edge=args.surface_edge)
    cloud_settings = CloudSettings(radius=args.cloud_radius, self_filter=not args.no_self_filter, surface=surface)
    options = PlanOptions(cloud=cloud_settings, timing=timing)
    robot = args.robot or "panda"  # our problem files name their own robot; --robot given must match it
    if cloud is not None and not args.scene and (args.request or args.start or args.goal):
        if args.request:
            start, goal = load_mbm_request(args.request, robot)
        elif args.start and args.goal:
            start, goal = np.array(args.start), np.array(args.goal)
        else:
            raise PlannerError("with --cloud or --bag give --request REQUEST.yaml, or both --start and --goal")
        problems = [Problem(Path(args.cloud or args.bag).stem, Scene([]), start, goal, robot)]
    elif args.scene or args.request:
        if not (args.scene and args.request):
            raise PlannerError("--scene and --request go together (a MotionBenchMaker pair)")
        problems = [load_mbm_problem(args.scene, args.request, robot)]
    elif args.problem:
        problems = load_any(args.problem, robot, args.index)  # with --index only that problem is read
        other = sorted({p.robot for p in problems} - {robot})
        if args.robot is not None and other:
            raise InputError(f"problem file {args.problem} is for robot '{other[0]}', --robot says '{args.robot}'")
    else:
        raise PlannerError(
            "give a PROBLEM file, --scene SCENE.yaml --request REQUEST.yaml, or --cloud CLOUD with --request or "
            "--start/--goal"
        )
    if args.index is not None and not args.problem:  # a PROBLEM's loader has picked it already
        problems = pick_index(problems, args.index, args.request or args.cloud)
    task = None
    if args.attach or args.upright is not None or args.approach is not None or args.retreat is not None:
        from ..planning.cartesian import Approach, Retreat

        for spec in args.attach or []:  # bad specs fail here, before planning
            parse_attach(spec, _robot_of(problems[0].robot))
        if args.upright is not None and not 0.0 <= args.upright <= 180.0:
            raise InputError(f"--upright must be a tolerance in degrees, 0 to 180; got {args.upright}")
        for move, value in ((Approach, args.approach), (Retreat, args.retreat)):
            if value is not None:
                move(value)
        task = (tuple(args.attach or ()), args.upright, args.approach, args.retreat)
    tasks = [(p.start, p.goal, cloud, p.robot, p.scene, options, task) for p in problems]
    ok, times, rows = 0, [], [None] * len(problems)
    for i, r in parallel.current().imap(_plan_task, tasks, desc="planning", progress=len(problems) > 1):
        p = problems[i]  # in the order they finish; rows and files are per problem
        ok += r.success
        times.append(r.timings["total"])
        _print_result(p.name, r)
        path = out if len(problems) == 1 else out.with_name(f"{out.stem}_{p.name.replace('/', '_')}{out.suffix}")
        if r.success or args.save_failures:
            r.save(path)
        if r.success and bag_out is not None:
            from ..world.bags import write_bag_trajectory

            target = bag_out if len(problems) == 1 else bag_out.with_name(f"{bag_out.name}_{p.name.replace('/', '_')}")
            write_bag_trajectory(target, r.trajectory, r.joint_names)
            print(f"{target}: the plan as trajectory_msgs/JointTrajectory on /planned_trajectory (ROS 2 bag, MCAP)")
        elif not r.success and not args.save_failures:  # a failed plan never replaces a file (an earlier good plan)
            print(
                f"{path} not written: the plan failed ({r.status}: {_one_line(r.message)}); "
                "--save-failures writes failed plans too"
            )
        if args.plot and r.success:
            from .render import plot_trajectory

            plot = Path(args.plot)
            plot = plot if len(problems) == 1 else plot.with_name(f"{plot.stem}_{p.name.replace('/', '_')}.png")
            plot_trajectory(r, options.timing.limits(_robot_of(p.robot)), plot, f"{p.name}: {r.info['trajectory']}")
        rows[i] = {
            "name": p.name,
            "success": r.success,
            "status": r.status,
            "time_s": r.timings["total"],
            "cost": r.cost if r.success else None,
            "min_clearance_m": r.min_clearance if r.success else None,
            "source": r.info.get("source"),
            "timings": r.timings,
        }
    median, p95 = np.median(times), np.percentile(times, 95)
    print(f"{ok}/{len(problems)} exact-verified; planning time median {median:.2f} s, p95 {p95:.2f} s")
    if args.json:
        from ..bench.common import machine

        summary = {"success": ok / len(problems), "time_median_s": float(median), "time_p95_s": float(p95)}
        _write_json({"rows": rows, **summary, "machine": machine(), "threads": args.threads}, args.json)
    return 0 if ok == len(problems) else 1


def cmd_train(args) -> int:
    from ..resources import models_dir

    robot = _robot_arg(args)
    shipped = models_dir() / robot.name
    folder = Path(args.out) if args.out else shipped if args.replace_shipped else Path("out/models") / robot.name
    if folder.resolve() == shipped.resolve() and not args.replace_shipped:
        raise PlannerError(
            f"{folder} is the shipped model folder of '{robot.name}'; pass --replace-shipped to overwrite it"
        )
    if args.replace_shipped and folder.resolve() != shipped.resolve():
        raise PlannerError(f"--replace-shipped writes into the shipped folder {shipped}, not into --out {folder}")
    if args.what == "sdf":
        from ..learned.sdf.data import SdfDataSettings
        from ..learned.sdf.pipeline import train_sdf_model
        from ..learned.sdf.train import SdfTrainSettings

        meta = train_sdf_model(
            robot,
            folder,
            SdfDataSettings(points_per_body=args.points, seed=args.seed),
            SdfTrainSettings(
                time_budget_s=args.time_budget, max_epochs=args.epochs, activation=args.activation, seed=args.seed
            ),
            n_jobs=args.jobs,
        )
        print(json.dumps(meta["training"], indent=1))
        print(f"saved {folder}")
        if not meta["selfcollision"]:
            robot_args = f"--robot {args.robot}" + (f" --srdf {args.srdf}" if args.srdf else "")
            command = f"planner train selfcollision {robot_args} --out {folder}"
            print(f"no self-collision model in {folder} yet: `{command}` adds one")
    else:
        from ..learned.selfcollision import SelfCollisionSettings, train_selfcollision

        settings = (
            SelfCollisionSettings(seed=args.seed)
            if args.small is None
            else SelfCollisionSettings.small(args.small, seed=args.seed)
        )
        model = train_selfcollision(robot, settings)
        model.save(folder)
        print(f"saved {folder}")
    return 0


def cmd_eval(args) -> int:
    from ..learned.model import load_model
    from ..resources import models_dir

    model = load_model(_robot_arg(args), folder=args.model)
    if args.what == "sdf":
        from ..learned.sdf.data import SdfDataSettings
        from ..learned.sdf.evaluate import evaluate_sdf

        data = model.meta.get("data", {})
        settings = SdfDataSettings(
            **{
                k: tuple(v) if isinstance(v, list) else v
                for k, v in data.items()
                if k in SdfDataSettings.__dataclass_fields__
            }
        )
        out = evaluate_sdf(
            model.robot, model, settings, test_points=args.points, n_jobs=args.jobs, configurations=args.configurations
        )
    else:
        from ..learned.selfcollision import evaluate_selfcollision

        if model.selfcollision is None:
            raise PlannerError(f"the model for '{model.robot.name}' has no self-collision part to evaluate")
        out = evaluate_selfcollision(model.robot, model.selfcollision)
    out["robot"] = model.robot.name
    _write_json(out, args.json)
    if args.record and args.what == "sdf":
        from ..errors import ModelError
        from ..files import write_json
        from ..learned.sdf.store import SDF_META, read_meta

        folder = Path(args.model or models_dir() / model.robot.name)
        meta = read_meta(folder, SDF_META, model.robot)  # re-read: only the figures change
        if meta["arrays_sha256"] != model.meta["arrays_sha256"]:
            raise ModelError(f"{folder / SDF_META} was replaced while the model was evaluated; figures not recorded")
        meta["accuracy"] = {k: v for k, v in out.items() if k != "robot"}
        write_json(folder / SDF_META, meta)  # atomic; arrays_sha256 does not cover the figures: it stays valid
        print(f"recorded the figures in {folder / SDF_META}")
    return 0


def cmd_reconstruct(args) -> int:
    from ..learned.model import load_model
    from ..learned.sdf.reconstruct import reconstruct

    out = _check_output(args.out, "--out")  # a prefix: <out>_<level>mm.ply and <out>.png
    model = load_model(_robot_arg(args))
    q = np.array(args.q, dtype=float) if args.q else 0.5 * (model.robot.lower + model.robot.upper)
    paths = reconstruct(model, q, out, levels=tuple(args.levels), resolution=args.resolution)
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_problems(args) -> int:
    """``planner problems generate``: new MotionBenchMaker-style problems; ``ranges``: the measured ranges."""
    from ..bench.generate import generate_problems, ranges_markdown

    if args.action == "ranges":
        print(ranges_markdown())
        return 0
    out = _check_output(args.out, "--out", folder=True)
    problems = generate_problems(args.family, args.count, args.seed, out)
    print(f"wrote {len(problems)} problem(s) of {args.family} (seed {args.seed}) to {out}")
    return 0


def _sources(given: str, valid: tuple[str, ...], where: str = "", flag: str = "--sources") -> tuple[str, ...]:
    """The comma-separated ``flag``, each one of ``valid``; an ``InputError`` naming the unknown ones."""
    sources = tuple(s for s in given.split(",") if s)
    unknown = sorted(set(sources) - set(valid))
    if unknown:
        raise InputError(f"{flag}: unknown {unknown}; valid{where}: {list(valid)}")
    return sources


def cmd_bench(args) -> int:
    _check_output(args.json, "--json", (".json",))  # before a run that may take hours
    if args.what == "distance":
        from ..bench.distance import bench_distance

        out = bench_distance(repeats=args.repeats)
    elif args.what == "trajopt":
        from ..bench.trajopt import bench_injected_selfcollision, bench_trajopt

        planners = tuple(name.strip() for name in args.planners.split(",") if name.strip())
        out = bench_trajopt(
            problems=args.problems,
            rrtstar_budget=args.rrtstar_budget,
            families=args.families,
            planners=planners,
            seed_validity=args.seed_validity,
            smooth=not args.stop_at_waypoints,
            generated=args.generated,
        )
        if not args.no_injection:
            out["selfcollision_injection"] = bench_injected_selfcollision()
    elif args.what == "ik":
        from ..bench.ik import bench_ik

        out = bench_ik(poses=args.poses)
    elif args.what == "posegoal":
        from ..bench.posegoal import bench_pose_goals

        out = bench_pose_goals(problems=args.problems)
    elif args.what == "reactive":
        from ..bench.reactive import bench_reactive, markdown_table
        from ..reactive.sim import Sensing

        modes = [m.strip() for m in args.sensing.split(",") if m.strip()]
        unknown = sorted(set(modes) - {m.value for m in Sensing})
        if unknown or not modes:
            raise InputError(f"--sensing: unknown {unknown or modes}; valid: {[m.value for m in Sensing]}")
        # the figure goes where --plot says, else beside --json (same name, .png), else nowhere
        plot = args.plot or (str(Path(args.json).with_suffix(".png")) if args.json else None)
        _check_output(plot, "--plot", (".png",))
        out = bench_reactive(
            trials=args.trials,
            parked=args.parked,
            sensing=tuple(Sensing(m) for m in modes),
            plot_path=plot,
            first=args.first,
            free_space=not args.no_free_space,
            cache=args.cache,
        )
        print(markdown_table(out))
    elif args.what == "manipulation":
        from ..bench.manipulation import SOURCES as HELD_SOURCES
        from ..bench.manipulation import bench_manipulation, markdown_table

        given = args.sources if args.sources != CLOUD_SOURCES else ",".join(HELD_SOURCES)
        sources = _sources(given, HELD_SOURCES, " for manipulation")
        out = bench_manipulation(
            per_family=args.families,
            first=args.first,
            sources=sources,
            ignored=not args.no_ignored,
            generated=args.generated,
        )
        print(markdown_table(out))
    elif args.what == "soak":  # writes --json itself at every sample: a run stopped early keeps its figures
        from ..bench.soak import soak_cli

        out = soak_cli(args.solves, args.every, args.json)
    elif args.what == "scaleout":  # starts its own local clusters: in-process, then 1 and 2 workers
        from ..bench.scaleout import bench_scaleout, markdown

        out = bench_scaleout(problems=args.problems, families=args.families)
        print(markdown(out))
    else:
        from ..bench.cloud import CERTIFICATES, SOURCES, bench_cloud

        sources = _sources(args.sources, SOURCES)
        out = bench_cloud(
            per_family=args.families,
            first=args.first,
            sources=sources,
            scaling=not args.no_scaling,
            generated=args.generated,
            certificates=_sources(args.certificates, CERTIFICATES, flag="--certificates"),
        )
    _write_json(out, args.json)
    return 0


def cmd_ik(args) -> int:
    from ..planning.ik import Pose, format_solutions, ik
    from ..world.scene import load_scene

    pose = Pose(np.array(args.pose[:3]), np.array(args.pose[3:]), frame=args.frame)
    scene = load_scene(args.scene) if args.scene else None
    result = ik(_robot_arg(args), pose, scene=scene)
    print(format_solutions(result))
    return 0 if result.success else 1


def cmd_view(args) -> int:
    from .viewer import view_cli

    _check_output(args.png, "--png", (".png",))
    return view_cli(args.plan, args.scene, args.port, args.host, args.png, args.cloud)


def cmd_react(args) -> int:
    from ..bench.reactive import run_scenario_cli

    _check_output(args.out, "--out", (".json",))
    return run_scenario_cli(args.scenario, args.controller, args.out, sensing=args.sensing)


class _Parser(argparse.ArgumentParser):
    """argparse with a usage error on one stderr line, ``planner <command>: error: <message>`` (exit 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see: {self.prog} --help)\n")


EXIT_CODES = """exit codes: 0 done (every plan verified); 1 a plan or run failed; 2 bad input (arguments, files);
74 a file could not be read or written (OS error); 70 internal error (a bug: --debug shows the traceback);
130 interrupted (Ctrl-C). Errors are one line on stderr: planner <command>: error: <message>."""


def cmd_export(args) -> int:
    from ..learned.model import load_model
    from .export import check_name, check_points, export_c, export_casadi

    if args.out is None and args.c is None:
        raise InputError("give --out F.casadi (a serialised casadi.Function), --c DIR (C sources), or both")
    check_points(args.points)
    check_name(args.name)
    out = _check_output(args.out, "--out", (".casadi",))
    folder = _check_output(args.c, "--c", folder=True)
    if (
        out is not None
        and folder is not None
        and out.with_suffix(".json").resolve() == (folder / f"{args.name}.json").resolve()
    ):
        raise InputError(f"--out '{out}' and --c '{folder}' would share the sidecar {out.with_suffix('.json')}")
    model = load_model(_robot_arg(args), folder=args.model)
    written = []
    if out is not None:
        written += export_casadi(model, args.points, out, args.name)
    if folder is not None:
        written += export_c(model, args.points, folder, args.name)
    for path in written:
        print(f"wrote {path}")
    return 0


def _add_where(parser: argparse.ArgumentParser) -> None:
    """``--scheduler`` / ``--workers``: where the command's parallel loops run (``planner.parallel``)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the parallel work on this Dask scheduler (tcp://HOST:8786; start it with `dask scheduler`, workers "
        "with `dask worker tcp://HOST:8786`)",
    )
    group.add_argument("--workers", type=int, metavar="N", help="run it on a local Dask cluster of N processes")


@contextlib.contextmanager
def _where(args):
    """The ``parallel.where`` block of ``--scheduler`` / ``--workers`` (in-process when neither is given)."""
    scheduler, workers = getattr(args, "scheduler", None), getattr(args, "workers", None)
    if scheduler is None and workers is None:
        yield None
        return
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1 (a local Dask cluster of that many processes); got {workers}")
    from .. import parallel

    with parallel.where(scheduler=scheduler, workers=workers) as runner:
        print(f"parallel work on: {runner.description} ({runner.workers} worker(s))", file=sys.stderr)
        yield runner


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="planner", description=__doc__, epilog=EXIT_CODES)
    common = argparse.ArgumentParser(add_help=False)  # accepted before or after the subcommand
    common.add_argument("--threads", type=int, default=argparse.SUPPRESS, help="torch/BLAS threads (default 1)")
    common.add_argument(
        "--log-level", default=argparse.SUPPRESS, choices=["debug", "info", "warning", "error"], help="default warning"
    )
    common.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="on an error, print the traceback too"
    )
    p.add_argument("--threads", type=int, default=1, help="torch/BLAS threads (default 1: fastest here)")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])
    p.add_argument("--debug", action="store_true", help="on an error, print the traceback too")
    sub = p.add_subparsers(dest="command", required=True)
    _add_parser = sub.add_parser
    sub.add_parser = lambda *a, **k: _add_parser(*a, parents=[common], **k)

    d = sub.add_parser("demo", help="plan the bundled simple scene and print the verified results")
    d.add_argument("--count", type=int, default=5, help="how many of its 50 problems")
    d.add_argument("--out", default="out/demo", help="folder for the plan files")
    d.set_defaults(func=cmd_demo)

    pl = sub.add_parser("plan", help="plan a problem file (ours or a MotionBenchMaker scene/request pair)")
    pl.add_argument("problem", nargs="?", help="our problem YAML, an MBM family folder or name")
    pl.add_argument("--scene", help="MotionBenchMaker sceneNNNN.yaml")
    pl.add_argument("--request", help="MotionBenchMaker requestNNNN.yaml")
    pl.add_argument("--cloud", help="point cloud (.ply, .pcd, .npy, .npz) in the robot base frame, m")
    pl.add_argument("--bag", help="a ROS 1 .bag or ROS 2 bag folder (.db3 / .mcap): the cloud from --cloud-topic")
    pl.add_argument("--cloud-topic", help="with --bag: the sensor_msgs/PointCloud2 topic")
    pl.add_argument(
        "--depth-topic",
        help="with --bag: a depth sensor_msgs/Image (16UC1 mm or 32FC1 m) or CompressedImage (compressedDepth png)",
    )
    pl.add_argument("--info-topic", help="with --depth-topic: its sensor_msgs/CameraInfo topic (the intrinsics)")
    pl.add_argument("--base-frame", help="with --bag: the robot's base frame; the bag's tf brings the cloud there")
    pl.add_argument("--bag-message", type=int, default=0, help="with --bag: which message of the topic (default 0)")
    pl.add_argument("--bag-out", help="also write the plan as a JointTrajectory into this new ROS 2 bag folder")
    pl.add_argument("--start", type=float, nargs="+", help="start configuration, rad (with --cloud)")
    pl.add_argument("--goal", type=float, nargs="+", help="goal configuration, rad (with --cloud)")
    pl.add_argument("--cloud-radius", type=float, help="m, the cloud certificate's r (default: from the spacing)")
    pl.add_argument("--no-self-filter", action="store_true", help="keep cloud points on the robot at the start")
    pl.add_argument(
        "--certificate",
        choices=("surface", "points"),
        default="surface",
        help="a cloud's certificate: the points and their estimated surface (default), or the points alone",
    )
    pl.add_argument("--surface-edge", type=float, help="m, the surface's longest triangle edge h (default: 4 r)")
    pl.add_argument("--rate", type=float, default=100.0, help="Hz: the exported trajectory's sampling rate, <= 10000")
    pl.add_argument("--vel-scale", type=float, default=1.0, help="fraction of the velocity limits, [0.001, 1]")
    pl.add_argument("--acc-scale", type=float, default=1.0, help="fraction of the acceleration limits, [0.001, 1]")
    pl.add_argument("--stop-at-waypoints", action="store_true", help="no spline: rest at every waypoint")
    pl.add_argument("--plot", help="PNG of the executed trajectory (positions, velocities, accelerations)")
    pl.add_argument(
        "--attach",
        action="append",
        metavar="KIND:SIZES[@LINK][+X,Y,Z]",
        help="an object held the whole way, e.g. box:0.05,0.05,0.1@panda_hand or cylinder:0.12,0.03 (at the tool point "
        "unless +X,Y,Z in the link frame is given) or mesh:cup.stl; repeatable",
    )
    pl.add_argument(
        "--upright", type=float, metavar="DEG", help="keep the tool axis that points up at the start within DEG of up"
    )
    pl.add_argument("--approach", type=float, metavar="M", help="the last M metres a straight line along the tool z")
    pl.add_argument(
        "--retreat", type=float, metavar="M", help="the first M metres a straight line back along the tool -z"
    )
    pl.add_argument("--index", type=int, help="only this problem of the file (0 to its count - 1)")
    pl.add_argument(
        "--robot", help="default: the robot the problem file names (panda for MotionBenchMaker and clouds); must match"
    )
    pl.add_argument("--out", default="plan.json", help=".json, .csv or .npz (checked before planning)")
    pl.add_argument(
        "--save-failures", action="store_true", help="write failed plans too (default: a failed plan writes no file)"
    )
    pl.add_argument("--json", help="also write every problem's figures and the summary here (.json)")
    _add_where(pl)
    pl.set_defaults(func=cmd_plan)

    t = sub.add_parser("train", help="train the learned SDF or the self-collision SVM")
    t.add_argument("what", choices=["sdf", "selfcollision"])
    t.add_argument("--robot", default="panda", help="a shipped robot's name or a URDF path")
    t.add_argument("--srdf", help="the SRDF of a --robot URDF (default: the one beside it, if only one)")
    t.add_argument(
        "--out",
        help="model folder (default out/models/<robot>, replaced file by file; train sdf and selfcollision into the"
        " same folder, then load it with --model / load_model(folder=...)); never the shipped models/<robot>"
        " unless --replace-shipped",
    )
    t.add_argument(
        "--replace-shipped",
        action="store_true",
        help="write into the shipped models/<robot>/ folder (overwrites the bundled model)",
    )
    t.add_argument("--points", type=int, default=4_000_000, help="sdf: training points per body")
    t.add_argument("--time-budget", type=float, default=2700.0, help="sdf: training seconds at most")
    t.add_argument("--epochs", type=int, default=400, help="sdf: epochs at most")
    t.add_argument("--activation", default="relu", choices=list(ACTIVATIONS))
    t.add_argument("--small", type=int, help="selfcollision: train on this many configurations (tests)")
    t.add_argument("--jobs", type=int, default=2)
    t.add_argument("--seed", type=int, default=0)
    _add_where(t)
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="accuracy of the learned SDF or SVM on independent data")
    e.add_argument("what", choices=["sdf", "selfcollision"])
    e.add_argument("--robot", default="panda", help="a shipped robot's name or a URDF path")
    e.add_argument("--srdf", help="the SRDF of a --robot URDF (default: the one beside it, if only one)")
    e.add_argument("--model", help="model folder (default the shipped one)")
    e.add_argument("--json", help="write the figures here")
    e.add_argument("--points", type=int, default=200_000, help="sdf: test points per body")
    e.add_argument("--configurations", type=int, default=100, help="sdf: whole-robot configurations")
    e.add_argument("--jobs", type=int, default=2)
    e.add_argument("--record", action="store_true", help="sdf: also store the figures in the model's metadata")
    _add_where(e)
    e.set_defaults(func=cmd_eval)

    r = sub.add_parser("reconstruct", help="zero and 5 cm isosurfaces of the learned SDF (mesh + PNG)")
    r.add_argument("--robot", default="panda", help="a shipped robot's name or a URDF path")
    r.add_argument("--srdf", help="the SRDF of a --robot URDF (default: the one beside it, if only one)")
    r.add_argument("--q", type=float, nargs="+", help="configuration (default mid-range)")
    r.add_argument("--levels", type=float, nargs="+", default=[0.0, 0.05])
    r.add_argument("--resolution", type=float, default=0.01, help="grid step, m")
    r.add_argument("--out", default="out/reconstruction")
    r.set_defaults(func=cmd_reconstruct)

    pr = sub.add_parser("problems", help="MotionBenchMaker-style problem generator: generate, ranges")
    pr_sub = pr.add_subparsers(dest="action", required=True)
    pg = pr_sub.add_parser("generate", parents=[common], help="new problems of one family: sceneNNNN + requestNNNN")
    pg.add_argument("--family", required=True, help="an MBM family, e.g. box_panda (`planner problems ranges`)")
    pg.add_argument("--count", type=int, required=True, help="how many problems (>= 1)")
    pg.add_argument("--seed", type=int, default=0, help="the seed (>= 0): the same seed gives the same files")
    pg.add_argument("--out", required=True, help="folder to write into (created if missing)")
    pr_sub.add_parser("ranges", parents=[common], help="print the ranges measured from the shipped problems")
    pr.set_defaults(func=cmd_problems)

    b = sub.add_parser("bench", help="benchmarks, JSON out")
    b.add_argument(
        "what",
        choices=["distance", "trajopt", "reactive", "ik", "posegoal", "cloud", "scaleout", "manipulation", "soak"],
    )
    b.add_argument("--json", "--out", help="write the results here")
    b.add_argument("--solves", type=int, default=2000, help="soak: solves in one process")
    b.add_argument("--every", type=int, default=100, help="soak: solves between samples of memory, files, threads")
    b.add_argument("--repeats", type=int, default=50, help="distance: timed repetitions")
    b.add_argument("--problems", type=int, default=50, help="trajopt, posegoal, scaleout: problems per scene")
    b.add_argument("--poses", type=int, default=1000, help="ik: reachable poses per scene")
    b.add_argument("--families", type=int, default=10, help="trajopt, cloud, manipulation: MBM problems per family")
    b.add_argument("--rrtstar-budget", type=float, default=50.0, help="trajopt: RRT* seconds")
    b.add_argument(
        "--planners",
        default="ours,paper_route,rrtconnect,rrtstar",
        help="trajopt: comma-separated, from ours, paper_route, rrtconnect, rrtstar (ours always runs)",
    )
    b.add_argument("--no-injection", action="store_true", help="trajopt: skip the self-collision injection run")
    b.add_argument("--stop-at-waypoints", action="store_true", help="trajopt: no spline, rest at every waypoint")
    b.add_argument(
        "--seed-validity",
        choices=["exact", "learned"],
        default="exact",
        help="trajopt: our OMPL seed's state validity, exact geometry or the learned D (> 0, exact self-collision)",
    )
    b.add_argument("--trials", type=int, default=50, help="reactive: scenarios")
    b.add_argument("--parked", type=int, default=5, help="reactive: extra scenarios, an obstacle parked on the target")
    b.add_argument(
        "--sensing", default="spheres,samples,camera", help="reactive: comma-separated, from spheres, samples, camera"
    )
    b.add_argument("--plot", help="reactive: the distance / pose-error figure (.png; default beside --json)")
    b.add_argument(
        "--first",
        type=int,
        default=0,
        help="cloud, manipulation: index of the first MBM problem per family; reactive: the first scenario seed",
    )
    b.add_argument(
        "--sources",
        default=CLOUD_SOURCES,
        help="cloud: comma-separated cloud sources; manipulation: from primitives, rig (default both)",
    )
    b.add_argument(
        "--no-ignored", action="store_true", help="manipulation: skip the run with the object ignored while carried"
    )
    b.add_argument("--no-scaling", action="store_true", help="cloud: skip the 10k / 100k / 1M point timings")
    b.add_argument(
        "--certificates",
        default="surface,points",
        help="cloud: comma-separated, from surface (the sensed surface and the points), points (the points alone)",
    )
    b.add_argument("--no-free-space", action="store_true", help="reactive: skip the free-space runs")
    b.add_argument(
        "--cache", help="reactive: keep each finished scenario in this folder and reuse it (a run in pieces)"
    )
    b.add_argument(
        "--generated",
        metavar="F:N:SEED[,...]",
        help="trajopt, cloud, manipulation: also N generated problems of family F (or all) from SEED "
        "(`planner problems generate`), reported apart as held out",
    )
    _add_where(b)
    b.set_defaults(func=cmd_bench)

    k = sub.add_parser("ik", help="collision-aware inverse kinematics for a tool pose")
    k.add_argument("--robot", default="panda", help="a shipped robot's name or a URDF path")
    k.add_argument("--srdf", help="the SRDF of a --robot URDF (default: the one beside it, if only one)")
    k.add_argument("--pose", type=float, nargs=7, required=True, metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"))
    k.add_argument("--frame", help="target frame (default the robot's tool frame)")
    k.add_argument("--scene", help="problem/scene YAML whose obstacles to avoid")
    k.set_defaults(func=cmd_ik)

    v = sub.add_parser("view", help="show a saved plan in the browser (or --png: render offscreen and exit)")
    v.add_argument("plan", help="plan .json written by `planner plan`")
    v.add_argument("--scene", help="problem/scene YAML whose obstacles and point cloud to draw")
    v.add_argument("--port", type=int, help="default 8080 or the next free port")
    v.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback only)")
    v.add_argument("--png", help="write this PNG instead of serving")
    v.add_argument("--cloud", help="point cloud file to draw (.ply, .pcd, .npy, .npz)")
    v.set_defaults(func=cmd_view)

    rc = sub.add_parser("react", help="run one reactive-control scenario and write its trajectory")
    rc.add_argument("scenario", type=int, help="scenario seed")
    rc.add_argument("--controller", default="NEO-SS", choices=["NEO", "NEO-SS"])
    rc.add_argument("--sensing", default="spheres", choices=["spheres", "samples", "camera"], help="what it sees")
    rc.add_argument("--out", default="out/react.json")
    rc.set_defaults(func=cmd_react)

    x = sub.add_parser("export", help="the learned D and dD/dq as a portable casadi.Function file or C sources")
    x.add_argument("what", choices=["casadi"])
    x.add_argument("--robot", default="panda", help="a shipped robot's name or a URDF path")
    x.add_argument("--srdf", help="the SRDF of a --robot URDF (default: the one beside it, if only one)")
    x.add_argument("--model", help="model folder (default the shipped one)")
    x.add_argument("--points", type=int, required=True, help="N, the fixed number of points per call (>= 1)")
    x.add_argument("--out", help="write the serialised casadi.Function here (.casadi; a .json sidecar beside it)")
    x.add_argument("--c", help="write C sources <name>.c, <name>.h and <name>.json into this folder")
    x.add_argument("--name", default="planner_distance", help="the function's (and C files') name, a C identifier")
    x.set_defaults(func=cmd_export)
    return p


EXIT_INPUT, EXIT_SOFTWARE, EXIT_IO, EXIT_INTERRUPTED = 2, 70, 74, 130  # sysexits EX_SOFTWARE / EX_IOERR


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit code (``EXIT_CODES``). Every error is one stderr line
    ``planner <command>: error: <message>``; ``--debug`` prints the traceback before it."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0), or a usage error already printed on one line (2)
        return exc.code if isinstance(exc.code, int) else EXIT_INPUT
    where = f"planner {args.command}"
    debug = args.debug
    start = time.perf_counter()
    try:
        if args.threads < 1:
            cores = os.cpu_count()
            raise InputError(f"--threads must be >= 1 (valid: 1 or more; {cores} cores here); got {args.threads}")
        logging.basicConfig(level=args.log_level.upper(), format="%(name)s: %(message)s")
        _threads(args.threads, args.command)
        with _where(args):
            code = args.func(args)
    except KeyboardInterrupt:
        _report(where, "interrupted", debug)
        return EXIT_INTERRUPTED
    except PlannerError as exc:
        _report(where, str(exc) or type(exc).__name__, debug)
        return EXIT_INPUT
    except OSError as exc:  # an unwritable or vanished path, a full disk, a closed pipe
        _report(where, _os_message(exc), debug)
        return EXIT_IO
    except Exception as exc:
        hint = "" if debug else " (run with --debug for the traceback)"
        _report(where, f"internal error: {type(exc).__name__}: {exc}{hint}", debug)
        return EXIT_SOFTWARE
    print(f"({time.perf_counter() - start:.1f} s)", file=sys.stderr)
    return code


def _report(where: str, message: str, debug: bool) -> None:
    """The error as one stderr line; with ``--debug`` the traceback first."""
    if debug:
        traceback.print_exc()
    print(f"{where}: error: {_one_line(message)}", file=sys.stderr)


def _os_message(exc: OSError) -> str:
    """``No space left on device: 'out/plan.json'``: the system's words and the file(s) involved."""
    what = exc.strerror or str(exc) or type(exc).__name__
    files = [f"'{f}'" for f in (exc.filename, exc.filename2) if f is not None]
    return f"{what}: {' -> '.join(files)}" if files else what


def console_main() -> None:
    """The ``planner`` command (and ``python -m planner``): ``main``, then the process ends without the interpreter's
    teardown when nothing is left running. The command's files are closed and its atexit handlers run; what is
    skipped is freeing every module and object, 0.11 s of a 1.1 s ``planner plan`` (measured from the end of ``main``
    to the exit; scipy's modules alone 0.08 s). With other threads alive (a Dask client's, an executor's) Python
    winds down as usual. ``main`` itself returns, for callers in the same process."""
    code = main()
    if threading.active_count() > 1:
        sys.exit(code)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (BrokenPipeError, ValueError):  # a reader closed the pipe (``| head``), or a stream was closed
        code = code or EXIT_IO
    atexit._run_exitfuncs()  # logging's flush and any handler a library registered
    os._exit(code)


if __name__ == "__main__":
    console_main()
