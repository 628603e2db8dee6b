"""Threads sharing one cloud checker, one scene checker and one robot: `python docs/thread_probe.py CALLS` makes
4 threads each check CALLS random picks of 400 fixed configurations at a 1 us switch interval and counts the
verdicts and distances that differ from the one-thread references (issue 18; 0 expected)."""

import json
import sys
import threading

import numpy as np

import planner
from planner.resources import problems_dir
from planner.world.cloud import CloudCollision
from planner.world.collision import SceneCollision
from planner.world.scene import load_problems

robot = planner.Robot.load("panda")
scene = load_problems(problems_dir() / "simple.yaml")[0].scene
cloud = scene.pointcloud(count=3000, seed=0)
cloud_check, scene_check = CloudCollision(robot, cloud), SceneCollision(robot, scene.obstacles)
Q = robot.random_configurations(400, np.random.default_rng(0))
cloud_free = np.array([cloud_check.valid(q) for q in Q])
scene_hit = np.array([scene_check.collides(q) for q in Q])
distance = np.array([robot.exact_distance(q, cloud[:200]).min() for q in Q])
print(f"{(~cloud_free).sum()} configurations collide with the cloud, {scene_hit.sum()} with the scene", file=sys.stderr)
calls = int(sys.argv[1]) if len(sys.argv) > 1 else 1500
counts = dict.fromkeys(["calls", "cloud_false_pass", "cloud_false_alarm", "scene_wrong", "distance_wrong"], 0)
lock = threading.Lock()


def work(seed: int) -> None:
    local = dict.fromkeys(counts, 0)
    for i in np.random.default_rng(seed).integers(0, len(Q), calls):
        free = cloud_check.valid(Q[i])
        local["calls"] += 1
        local["cloud_false_pass"] += bool(free and not cloud_free[i])
        local["cloud_false_alarm"] += bool(not free and cloud_free[i])
        local["scene_wrong"] += bool(scene_check.collides(Q[i]) != scene_hit[i])
        local["distance_wrong"] += bool(robot.exact_distance(Q[i], cloud[:200]).min() != distance[i])
    with lock:
        for key, value in local.items():
            counts[key] += value


sys.setswitchinterval(1e-6)
workers = [threading.Thread(target=work, args=(seed,)) for seed in range(4)]
for w in workers:
    w.start()
for w in workers:
    w.join()
print(json.dumps(counts))
