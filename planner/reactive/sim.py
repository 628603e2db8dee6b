"""Moving-sphere scenarios and their kinematic simulation, judged every step by the exact geometry.

A scenario: the arm servos from a start configuration to a reachable tool pose (the FK of a nearby
collision-free configuration) while 1-3 spheres fly at it. Each sphere is aimed so that it would hit
the arm along the naive motion (the same QP without obstacle rows): its centre passes through a
point on an arm body at the instant the naive motion reaches it. Spheres start 0.5-1.0 m from that
point and never pass near the shoulder (links 0-2), which cannot dodge. A parked scenario has one
sphere sitting on the target's tool bodies throughout: no collision-free reach exists.

What the controllers see (``Sensing``): the exact primitives with their velocities (NEO) or their exact
surface samples (NEO-SS), re-sampled every step; noisy surface samples; or the cloud of a simulated
depth-camera rig (``planner.world.camera``), segmented per sphere. Clouds come with a known speed bound.
Nothing here names a robot's bodies: any arm's model works.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path

import numpy as np
import pinocchio as pin
import trimesh

from ..errors import InputError
from ..files import write_json
from ..robot.arm import Robot
from ..world.camera import DepthCamera, camera_rig, capture_cloud
from ..world.obstacle import Obstacle
from .controller import ReactiveController
from .world import Observation


class Sensing(Enum):
    """How the controllers see the spheres."""

    SPHERES = "spheres"  # NEO: exact primitives and velocities; NEO-SS: exact surface samples
    SAMPLES = "samples"  # surface samples with Gaussian noise, both controllers from the points
    CAMERA = "camera"  # the cloud of a depth-camera rig, both controllers from the points


@dataclass(frozen=True)
class ScenarioSettings:
    """How scenarios are drawn and simulated."""

    duration: float = 10.0  # s, simulated time (the time limit for reaching the target)
    dt: float = 0.01  # s, control period and integration step
    max_spheres: int = 3  # 1..max_spheres spheres per scenario
    radius: tuple[float, float] = (0.05, 0.10)  # m, sphere radius range
    speed: tuple[float, float] = (0.15, 0.25)  # m/s, sphere speed range (about 0.2 m/s, as in the paper)
    distance: tuple[float, float] = (0.5, 1.0)  # m, a sphere's start distance from its aim point
    points_per_sphere: int = 200  # surface samples per sphere per step
    joint_margin: float = 0.1  # rad, start and goal configurations this far inside the joint limits
    goal_step: float = 1.0  # rad, goal = start + U(-goal_step, goal_step) per joint
    travel: tuple[float, float] = (0.3, 0.8)  # m, tool travel between start and target
    min_height: float = 0.05  # m, tool above the base plane at start and goal
    self_clearance: float = 0.01  # m, exact self distance at start and goal
    start_clearance: float = 0.2  # m, every sphere at least this far from the arm at t = 0
    base_clearance: float = 0.15  # m, sphere paths stay this far from the shoulder bodies (at the start)
    shoulder: int = 3  # the first bodies of the chain (Panda: link0-2) cannot move out of the way
    aim_bodies: tuple[str, ...] | None = None  # bodies the spheres are aimed at; None: all after the shoulder
    attempts: int = 1000  # draws allowed for the configurations and for each sphere before giving up
    sample_noise: float = 0.005  # m, standard deviation of the noise on surface samples (Sensing.SAMPLES)
    cameras: int = 4  # depth cameras on a circle around the workspace (Sensing.CAMERA)
    # the rig sees every sphere within d_i of the arm's start or target with >= 10 points (245 of 245 checks)
    camera_pixels: tuple[int, int] = (128, 96)  # width, height of each camera
    camera_center: tuple[float, float, float] = (0.2, 0.0, 0.6)  # m, what the rig looks at
    camera_radius: float = 1.6  # m, the rig circle's radius
    camera_height: float = 1.2  # m, the cameras' height
    camera_fov: float = 80.0  # degrees, horizontal field of view

    @property
    def steps(self) -> int:
        return round(self.duration / self.dt)

    def camera_rig(self) -> list[DepthCamera]:
        width, height = self.camera_pixels
        return camera_rig(
            self.camera_center,
            self.camera_radius,
            self.camera_height,
            count=self.cameras,
            width=width,
            height=height,
            fov=self.camera_fov,
        )


@dataclass(frozen=True)
class MovingSphere:
    """A sphere at constant velocity until ``stop`` (s), then at rest: centre(t) = centre + velocity min(t, stop)."""

    centre: np.ndarray  # (3,) m at t = 0
    velocity: np.ndarray  # (3,) m/s
    radius: float  # m
    stop: float = np.inf  # s

    def at(self, t: float) -> Obstacle:
        pose = np.eye(4)
        pose[:3, 3] = self.centre + self.velocity * min(t, self.stop)
        return Obstacle("sphere", (self.radius,), pose, "moving sphere")

    def velocity_at(self, t: float) -> np.ndarray:
        return self.velocity if t < self.stop else np.zeros(3)


@dataclass(frozen=True)
class Scenario:
    """One reproducible reactive-control problem."""

    seed: int
    q_start: np.ndarray  # (n,) rad
    q_goal: np.ndarray  # (n,) rad; its tool pose is the target
    target: np.ndarray  # (4, 4) world-from-tool target
    spheres: tuple[MovingSphere, ...]
    aims: tuple[str, ...]  # body each sphere was aimed at
    naive_collision_time: float | None  # s, when the naive motion first collides (None: never)
    naive_reach_time: float | None  # s, when the naive motion reaches the target (None: not within the duration)
    parked: bool = False  # the first sphere comes to rest on the target's tool bodies

    def obstacles_at(self, t: float) -> list[Obstacle]:
        return [s.at(t) for s in self.spheres]

    @property
    def speed_bound(self) -> float:
        """m/s, the fastest sphere's speed: the bound a point-cloud controller is given."""
        return max((float(np.linalg.norm(s.velocity)) for s in self.spheres), default=0.0)

    def observe(self, t: float, count: int, rng: np.random.Generator, noise: float = 0.0) -> Observation:
        """What the controllers see at time t: exact spheres and velocities, and fresh surface samples
        (``count`` per sphere, each moved by Gaussian noise of ``noise`` m per axis)."""
        obstacles = self.obstacles_at(t)
        v = rng.normal(size=(len(obstacles), count, 3))
        v /= np.linalg.norm(v, axis=2, keepdims=True)
        points = (
            np.zeros((0, 3))
            if not obstacles
            else np.concatenate([o.pose[:3, 3] + o.size[0] * u for o, u in zip(obstacles, v)])
        )
        if noise > 0:
            points = points + rng.normal(scale=noise, size=points.shape)
        labels = np.repeat(np.arange(len(obstacles)), count)
        velocities = np.array([s.velocity_at(t) for s in self.spheres]).reshape(-1, 3)
        return Observation(tuple(obstacles), velocities, points, labels, self.speed_bound)

    def capture(self, t: float, cameras: list[DepthCamera], seed: int) -> Observation:
        """The depth-camera rig's cloud at time t (no exact primitives), each point labelled with the sphere whose
        surface is nearest (the segmentation a tracker would give). The arm is not cast: it neither occludes the
        spheres nor needs filtering out (an ideal self filter)."""
        obstacles = self.obstacles_at(t)
        points = capture_cloud(cameras, obstacles, seed=seed)
        if len(obstacles) and len(points):
            centres = np.array([o.pose[:3, 3] for o in obstacles])
            radii = np.array([o.size[0] for o in obstacles])
            labels = np.argmin(np.linalg.norm(points[:, None] - centres[None], axis=2) - radii[None], axis=1)
        else:
            labels = np.zeros(len(points), dtype=int)
        return Observation(points=points, labels=labels, speed_bound=self.speed_bound)

    def observation(
        self, t: float, sensing: Sensing, settings: ScenarioSettings, rng: np.random.Generator, cameras=None
    ) -> Observation:
        """What the controllers see at time t under ``sensing`` (``cameras``: the rig, for Sensing.CAMERA)."""
        if sensing is Sensing.CAMERA:
            return self.capture(t, cameras if cameras is not None else settings.camera_rig(), int(rng.integers(2**31)))
        noise = settings.sample_noise if sensing is Sensing.SAMPLES else 0.0
        world = self.observe(t, settings.points_per_sphere, rng, noise)
        if sensing is Sensing.SAMPLES:  # the points only
            return Observation(points=world.points, labels=world.labels, speed_bound=world.speed_bound)
        return world

    def without_obstacles(self) -> Scenario:
        """The same start and target in free space."""
        return replace(self, spheres=(), aims=(), naive_collision_time=None)


@dataclass
class RunResult:
    """One simulated run; per-step arrays have one entry per judged step."""

    controller: str
    seed: int
    t: np.ndarray  # (S,) s
    q: np.ndarray  # (S, n) rad
    clearance: np.ndarray  # (S,) m, exact minimum robot-obstacle distance
    collided: bool  # an obstacle contact or a self-collision (exact) at some step
    self_collided: bool
    collision_time: float | None  # s
    reached: bool  # the pose error fell below the threshold within the duration
    reach_time: float | None  # s
    final_error: float  # summed |pose error| (m + rad) at the last step
    within_limits: bool  # every configuration inside the joint limits
    solver_failures: int
    step_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (S - 1,) controller wall time per step
    step_cpu_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (S - 1,) its thread CPU time
    pose_error: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (S,) summed |pose error| (m + rad)
    relaxed_steps: int = 0  # steps whose QP had to relax its rows (they could not all be met)
    sensing: str = Sensing.SPHERES.value

    @property
    def success(self) -> bool:
        return not self.collided

    def to_json(self) -> dict:
        return {
            "controller": self.controller,
            "seed": self.seed,
            "t": self.t.round(4).tolist(),
            "q": self.q.round(6).tolist(),
            "min_distance": self.clearance.round(6).tolist(),
            "collided": self.collided,
            "self_collided": self.self_collided,
            "collision_time": self.collision_time,
            "reached": self.reached,
            "reach_time": self.reach_time,
            "final_error": self.final_error,
            "within_limits": self.within_limits,
            "solver_failures": self.solver_failures,
            "step_ms_median": float(np.median(self.step_ms)) if len(self.step_ms) else None,
            "pose_error": self.pose_error.round(6).tolist(),
            "relaxed_steps": self.relaxed_steps,
            "sensing": self.sensing,
        }

    def save(self, path: str | Path) -> Path:
        return write_json(path, self.to_json(), indent=None)


def self_distance(robot: Robot, q: np.ndarray) -> float:
    """Exact minimum distance (m) over the SRDF-filtered self-collision pairs (coal; a few ms)."""
    geometry = robot.geometry
    data = robot.model.createData()
    pin.computeDistances(robot.model, data, geometry.self_model, geometry.self_data, robot.pin_q(q))
    return float(min(r.min_distance for r in geometry.self_data.distanceResults))


def _valid_configuration(robot: Robot, q: np.ndarray, settings: ScenarioSettings) -> bool:
    return robot.frame_pose(q)[2, 3] > settings.min_height and self_distance(robot, q) > settings.self_clearance


def naive_motion(
    robot: Robot, servo: ReactiveController, q_start: np.ndarray, target: np.ndarray, settings: ScenarioSettings
) -> tuple[np.ndarray, float | None]:
    """(S + 1, n) configurations of the obstacle-free servo from q_start towards target, and its reach time (s)."""
    servo.reset()
    servo.set_target(target)
    q, out, world, reach = q_start.copy(), [q_start.copy()], Observation(), None
    for i in range(settings.steps):
        result = servo.step(q, world)
        if result.arrived and reach is None:
            reach = i * settings.dt
        q = q + settings.dt * result.qdot
        out.append(q.copy())
    return np.array(out), reach


def _base_clear(robot: Robot, q: np.ndarray, sphere: MovingSphere, settings: ScenarioSettings) -> bool:
    """The sphere's whole path keeps ``base_clearance`` from the shoulder bodies at q (exact, on 5 cm steps)."""
    length = np.linalg.norm(sphere.velocity) * settings.duration
    t = np.linspace(0.0, settings.duration, max(2, int(length / 0.05) + 1))
    path = sphere.centre + np.minimum(t, sphere.stop)[:, None] * sphere.velocity
    poses = robot.body_poses(q)
    for k in range(settings.shoulder):
        T = poses[k]
        clearance = robot.geometry.body_distance(k, (path - T[:3, 3]) @ T[:3, :3]).min() - sphere.radius
        if clearance < settings.base_clearance:
            return False
    return True


def _aim_bodies(robot: Robot, settings: ScenarioSettings) -> tuple[str, ...]:
    aims = settings.aim_bodies or tuple(robot.bodies[settings.shoulder :])
    unknown = sorted(set(aims) - set(robot.bodies))
    if unknown:
        raise InputError(f"aim_bodies {unknown} are not bodies of {robot.name}; valid: {', '.join(robot.bodies)}")
    return aims


def first_collision(robot: Robot, Q: np.ndarray, spheres: tuple[MovingSphere, ...], dt: float) -> float | None:
    """Time (s) of the first exact contact of configurations Q (S, n) sampled every dt with the spheres."""
    for i, q in enumerate(Q):
        if robot.geometry.obstacle_clearance(q, [s.at(i * dt) for s in spheres]) <= 0:
            return i * dt
    return None


def tool_bodies(robot: Robot) -> list[int]:
    """Bodies rigid with the tool frame: the target pose fixes them, whatever configuration reaches it."""
    joint = robot.model.frames[robot.tool_frame_id].parentJoint - 1
    return [k for k, j in enumerate(robot.chain.body_joint) if j == joint]


def target_clearance(robot: Robot, scenario: Scenario, settings: ScenarioSettings) -> np.ndarray:
    """(S + 1,) m, exact clearance between the spheres and the tool bodies at the target, at every step."""
    t = np.arange(settings.steps + 1) * settings.dt
    poses = robot.body_poses(scenario.q_goal)
    out = np.full(len(t), np.inf)
    for sphere in scenario.spheres:
        path = sphere.centre + np.minimum(t, sphere.stop)[:, None] * sphere.velocity
        for k in tool_bodies(robot):
            T = poses[k]
            d = robot.geometry.body_distance(k, (path - T[:3, 3]) @ T[:3, :3]) - sphere.radius
            out = np.minimum(out, d)
    return out


def reach_exists(robot: Robot, scenario: Scenario, settings: ScenarioSettings, clearance: float) -> bool:
    """False when no collision-free reach exists: from the naive motion's arrival (t = 0 if it never arrives) to the
    end, some sphere stays within ``clearance`` (the obstacle dampers' stop distance) of the tool bodies at the
    target, which every configuration reaching the target pose shares (an obstacle parked on the target)."""
    start = round((scenario.naive_reach_time or 0.0) / settings.dt)
    return bool((target_clearance(robot, scenario, settings)[start:] >= clearance).any())


def make_scenario(
    robot: Robot,
    seed: int,
    servo: ReactiveController,
    settings: ScenarioSettings | None = None,
    parked: bool = False,
) -> Scenario:
    """A deterministic scenario for ``seed``; ``servo`` (``build_servo``) gives the naive motion spheres aim at.

    ``parked``: the first sphere sits still, from the start to the end, with its centre on the surface of the
    tool bodies at the target, so no collision-free reach exists; the others are drawn as usual.
    """
    settings = settings or ScenarioSettings()
    aim_bodies = _aim_bodies(robot, settings)
    rng = np.random.default_rng([seed, 0])
    lower, upper = robot.lower + settings.joint_margin, robot.upper - settings.joint_margin
    for _ in range(settings.attempts):
        q_start = rng.uniform(lower, upper)
        if not _valid_configuration(robot, q_start, settings):
            continue
        q_goal = np.clip(q_start + rng.uniform(-settings.goal_step, settings.goal_step, robot.n), lower, upper)
        travel = np.linalg.norm(robot.frame_pose(q_goal)[:3, 3] - robot.frame_pose(q_start)[:3, 3])
        if settings.travel[0] <= travel <= settings.travel[1] and _valid_configuration(robot, q_goal, settings):
            break
    else:
        raise InputError(f"no start/goal pair met {settings} in {settings.attempts} draws (seed {seed})")
    target = robot.frame_pose(q_goal)
    Q, naive_reach = naive_motion(robot, servo, q_start, target, settings)
    spheres, aims = [], []
    tool = [robot.bodies[k] for k in tool_bodies(robot)]
    for i in range(rng.integers(1, settings.max_spheres + 1)):
        park = parked and i == 0
        for _ in range(settings.attempts):
            radius = rng.uniform(*settings.radius)
            speed = rng.uniform(*settings.speed)
            distance = rng.uniform(*settings.distance)
            step = min(round(distance / speed / settings.dt), settings.steps)
            body = str(rng.choice(tool if park else aim_bodies))
            k = robot.bodies.index(body)
            point, _ = trimesh.sample.sample_surface(robot.bodies_info[k].mesh, 1, seed=int(rng.integers(2**31)))
            T = robot.body_poses(q_goal if park else Q[step])[k]
            aim = T[:3, :3] @ point[0] + T[:3, 3]
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            if park:
                sphere = MovingSphere(aim, np.zeros(3), radius, 0.0)
            else:
                sphere = MovingSphere(aim - distance * direction, speed * direction, radius)
            start = robot.geometry.obstacle_clearance(q_start, [sphere.at(0.0)])
            if start >= settings.start_clearance and _base_clear(robot, q_start, sphere, settings):
                break
        else:
            raise InputError(f"no sphere path met {settings} in {settings.attempts} draws (seed {seed})")
        spheres.append(sphere)
        aims.append(body)
    spheres = tuple(spheres)
    return Scenario(
        seed,
        q_start,
        q_goal,
        target,
        spheres,
        tuple(aims),
        first_collision(robot, Q, spheres, settings.dt),
        naive_reach,
        parked,
    )


class ObservationStream:
    """What the controllers see at each step of one scenario under one sensing, drawn in step order from the
    scenario's own stream (seeded by its seed) and kept: every controller run on it sees the same clouds, and
    the second run reuses the first's (the camera rig's ray casting is most of a camera run's time)."""

    def __init__(self, scenario: Scenario, sensing: Sensing, settings: ScenarioSettings):
        self.scenario, self.sensing, self.settings = scenario, sensing, settings
        self._rng = np.random.default_rng([scenario.seed, 1])
        self._cameras = settings.camera_rig() if sensing is Sensing.CAMERA else None
        self._seen: list[Observation] = []

    def at(self, step: int) -> Observation:
        """The observation at step ``step`` (t = step dt)."""
        while len(self._seen) <= step:
            t = len(self._seen) * self.settings.dt
            self._seen.append(self.scenario.observation(t, self.sensing, self.settings, self._rng, self._cameras))
        return self._seen[step]


def simulate(
    robot: Robot,
    controller: ReactiveController,
    scenario: Scenario,
    name: str,
    settings: ScenarioSettings | None = None,
    sensing: Sensing = Sensing.SPHERES,
    stream: ObservationStream | None = None,
) -> RunResult:
    """Run ``controller`` on ``scenario``: q += qdot dt, the exact judge at every step, stop at the first collision.

    The controller sees the spheres as ``sensing`` says (``Scenario.observation``, through ``stream``: pass one
    to share its observations between runs; it must be of this scenario and sensing); the judge always uses
    the exact spheres. The step time is the controller's ``step`` alone (kinematics, obstacle rows, QP), not
    the judge nor the sensing.
    """
    settings = settings or ScenarioSettings()
    if stream is None:
        stream = ObservationStream(scenario, sensing, settings)
    elif stream.scenario is not scenario or stream.sensing is not sensing or stream.settings != settings:
        raise InputError(
            f"the observation stream is of scenario {stream.scenario.seed} ({stream.sensing.value}), "
            f"not of scenario {scenario.seed} ({sensing.value})"
        )
    controller.reset()
    controller.set_target(scenario.target)
    failures0 = controller.failures
    q = scenario.q_start.copy()
    ts, qs, clear, wall, cpu, errors = [], [], [], [], [], []
    collided = self_hit = False
    reach_time = None
    within = True
    relaxed = 0
    for i in range(settings.steps + 1):
        t = i * settings.dt
        ts.append(t)
        qs.append(q.copy())
        clear.append(robot.geometry.obstacle_clearance(q, scenario.obstacles_at(t)))
        self_hit = robot.geometry.in_self_collision(q)
        within &= bool(np.all((q >= robot.limit_lower) & (q <= robot.limit_upper)))
        if clear[-1] <= 0 or self_hit or i == settings.steps:
            collided = clear[-1] <= 0 or self_hit
            controller.conf.update(q)
            errors.append(float(np.abs(controller.pose_task.compute_error(controller.conf)).sum()))
            break
        world = stream.at(i)
        w0, c0 = time.perf_counter(), time.thread_time()
        result = controller.step(q, world)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
        errors.append(float(np.abs(result.error).sum()))
        relaxed += result.relaxation > 1e-6
        if result.arrived and reach_time is None:
            reach_time = t
        q = q + settings.dt * result.qdot
    return RunResult(
        name,
        scenario.seed,
        np.array(ts),
        np.array(qs),
        np.array(clear),
        collided,
        self_hit,
        ts[-1] if collided else None,
        reach_time is not None,
        reach_time,
        errors[-1],
        within,
        controller.failures - failures0,
        1e3 * np.array(wall),
        1e3 * np.array(cpu),
        np.array(errors),
        relaxed,
        sensing.value,
    )
