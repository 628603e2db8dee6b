"""Shared objects built once per key (robots by name, models, solvers, compiled functions), in caches the
caller can drop: ``planner.clear_caches()`` empties all of them, ``cache.clear()`` one. Thread-safe: two
threads asking for the same key get the same object, built once. A cache whose keys grow with what a long-running
process sees (scenes, clouds, held objects) takes a ``maxsize``: past it, the least recently used entry goes."""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

from .errors import InputError

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")

_ALL: weakref.WeakSet[Cache] = weakref.WeakSet()


class Cache(Generic[K, V]):
    """``cache(key)``: ``build(key)`` the first time, the same object after (until ``clear``, or until ``maxsize``
    other keys were used more recently: then it is evicted and built again when asked)."""

    def __init__(self, build: Callable[[K], V], name: str = "", maxsize: int | None = None):
        if maxsize is not None and (isinstance(maxsize, bool) or not isinstance(maxsize, int) or maxsize < 1):
            raise InputError(f"Cache maxsize must be None (unbounded) or an int >= 1; got {maxsize!r}")
        self._build, self.name = build, name or getattr(build, "__name__", "cache")
        self.maxsize = maxsize
        self.evictions = 0  # entries dropped for maxsize since the cache was made
        self._values: OrderedDict[K, V] = OrderedDict()  # least recently used first
        self._lock = threading.RLock()  # reentrant: a build may ask another key of the same cache
        _ALL.add(self)

    def __call__(self, key: K) -> V:
        with self._lock:
            if key in self._values:
                self._values.move_to_end(key)
                return self._values[key]
            value = self._build(key)
            self._values[key] = value
            self._values.move_to_end(key)  # a nested build may have evicted or reordered
            if self.maxsize is not None:
                while len(self._values) > self.maxsize:
                    self._values.popitem(last=False)
                    self.evictions += 1
            return value

    def __len__(self) -> int:
        return len(self._values)

    def __contains__(self, key: object) -> bool:
        with self._lock:
            return key in self._values

    def values(self) -> list[V]:
        """The objects built so far (least recently used first)."""
        with self._lock:
            return list(self._values.values())

    def clear(self) -> None:
        with self._lock:
            self._values.clear()

    def __repr__(self) -> str:
        bound = "" if self.maxsize is None else f" of {self.maxsize}"
        return f"Cache({self.name!r}, {len(self)}{bound} entries)"


def clear_caches() -> None:
    """Drop every shared object (robots, models, solvers, compiled functions); the next call rebuilds them."""
    for cache in list(_ALL):
        cache.clear()


def cache_sizes() -> dict[str, dict]:
    """``{name: {"entries": n, "maxsize": m or None, "evictions": e}}`` for every live ``Cache``, sorted by name
    (for long-run reports: ``planner bench soak``). Two caches of the same name are told apart by ``#2``, ..."""
    out: dict[str, dict] = {}
    for cache in sorted(list(_ALL), key=lambda c: c.name):
        name, i = cache.name, 2
        while name in out:
            name, i = f"{cache.name}#{i}", i + 1
        out[name] = {"entries": len(cache), "maxsize": cache.maxsize, "evictions": cache.evictions}
    return out
