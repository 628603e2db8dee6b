"""planner.cache: built once per key, least-recently-used eviction past maxsize, thread-safe, sizes reported."""

import threading
import time

import numpy as np
import pytest

from planner.cache import Cache, cache_sizes, clear_caches
from planner.errors import InputError


def counting_cache(maxsize=None, delay=0.0):
    built = []

    def build(key):
        time.sleep(delay)
        built.append(key)
        return [key]  # a new object per build: identity tells a rebuild

    return Cache(build, "test cache", maxsize=maxsize), built


def test_builds_once_per_key_and_returns_the_same_object():
    cache, built = counting_cache()
    first = cache("a")
    assert cache("a") is first
    assert built == ["a"]
    assert len(cache) == 1 and "a" in cache and "b" not in cache


def test_least_recently_used_entry_is_evicted_past_maxsize():
    cache, built = counting_cache(maxsize=2)
    a = cache("a")
    cache("b")
    assert cache("a") is a  # a is now the most recent: b goes first
    cache("c")
    assert len(cache) == 2 and "b" not in cache and "a" in cache and "c" in cache
    assert cache.evictions == 1
    cache("b")  # rebuilt; a is now the least recently used
    assert built == ["a", "b", "c", "b"]
    assert "a" not in cache and cache.evictions == 2
    assert cache("c") is cache("c")


def test_unbounded_cache_never_evicts():
    cache, _ = counting_cache()
    for i in range(500):
        cache(i)
    assert len(cache) == 500 and cache.evictions == 0


@pytest.mark.parametrize("bad", [0, -1, 1.5, "8", True])
def test_bad_maxsize_is_an_input_error(bad):
    with pytest.raises(InputError, match="maxsize"):
        Cache(lambda k: k, "bad", maxsize=bad)


def test_a_build_may_ask_other_keys_of_the_same_cache_even_when_evicting():
    cache = Cache(lambda k: 0 if k == 0 else cache(k - 1) + 1, "recursive", maxsize=2)
    assert cache(5) == 5
    assert len(cache) == 2 and 5 in cache


def test_threads_asking_one_key_get_one_object_built_once():
    cache, built = counting_cache(maxsize=4, delay=0.02)
    barrier, got = threading.Barrier(8), []

    def ask():
        barrier.wait()
        got.append(cache("k"))

    threads = [threading.Thread(target=ask) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert built == ["k"] and all(g is got[0] for g in got)


def test_threads_over_many_keys_keep_the_bound():
    cache, _ = counting_cache(maxsize=3)
    errors = []

    def hammer(seed):
        try:
            for i in range(300):
                key = (seed * 7 + i) % 10
                assert cache(key) == [key]
                assert len(cache) <= 3
        except Exception as exc:  # collected: an assertion in a thread does not fail the test by itself
            errors.append(exc)

    threads = [threading.Thread(target=hammer, args=(s,)) for s in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(cache) <= 3 and cache.evictions > 0


def test_cache_sizes_reports_every_cache_and_clear_caches_empties_them():
    cache, _ = counting_cache(maxsize=5)
    cache(1)
    cache(2)
    sizes = cache_sizes()
    mine = [v for k, v in sizes.items() if k.startswith("test cache")]
    assert {"entries": 2, "maxsize": 5, "evictions": 0} in mine
    clear_caches()
    assert len(cache) == 0


def test_caches_that_grow_with_scenes_clouds_or_held_objects_are_bounded():
    import planner.learned.symbolic  # each module registers its caches
    import planner.planning.ik
    import planner.planning.rows
    import planner.planning.solver
    import planner.planning.trajopt  # noqa: F401

    sizes = cache_sizes()
    for name in (
        "trajopt smooth terms by (robot, T)",
        "trajopt step terms by robot",
        "robots holding objects",
        "IK solvers by (robot or model, settings)",
        "IK models by robot",
        "NumPy networks by model",
        "CasADi twins by model",
    ):
        assert sizes[name]["maxsize"] is not None, name


def test_a_scene_keeps_a_bounded_number_of_sampled_clouds():
    from planner.world.obstacle import Obstacle
    from planner.world.scene import SAMPLES_KEPT, Scene

    scene = Scene([Obstacle("box", (0.2, 0.2, 0.2), np.eye(4), "box")])
    first = scene.pointcloud(500.0, seed=0)
    for seed in range(1, 3 * SAMPLES_KEPT):
        scene.pointcloud(500.0, seed=seed)
        scene.pointcloud(500.0, seed=0)  # used again and again: never the one evicted
        assert scene.samples_cached <= SAMPLES_KEPT
    assert scene.samples_cached == SAMPLES_KEPT
    np.testing.assert_array_equal(scene.pointcloud(500.0, seed=0), first)
    np.testing.assert_array_equal(scene.pointcloud(500.0, seed=1), Scene(scene.obstacles).pointcloud(500.0, seed=1))
