"""Shared objects built once per key (robots by name, models, solvers, compiled functions), in caches the
caller can drop: ``planner.clear_caches()`` empties all of them, ``cache.clear()`` one. Thread-safe: two
threads asking for the same key get the same object, built once."""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")

_ALL: weakref.WeakSet[Cache] = weakref.WeakSet()


class Cache(Generic[K, V]):
    """``cache(key)``: ``build(key)`` the first time, the same object after (until ``clear``)."""

    def __init__(self, build: Callable[[K], V], name: str = ""):
        self._build, self.name = build, name or getattr(build, "__name__", "cache")
        self._values: dict[K, V] = {}
        self._lock = threading.RLock()  # reentrant: a build may ask another key of the same cache
        _ALL.add(self)

    def __call__(self, key: K) -> V:
        with self._lock:
            if key not in self._values:
                self._values[key] = self._build(key)
            return self._values[key]

    def __len__(self) -> int:
        return len(self._values)

    def values(self) -> list[V]:
        """The objects built so far."""
        with self._lock:
            return list(self._values.values())

    def clear(self) -> None:
        with self._lock:
            self._values.clear()

    def __repr__(self) -> str:
        return f"Cache({self.name!r}, {len(self)} entries)"


def clear_caches() -> None:
    """Drop every shared object (robots, models, solvers, compiled functions); the next call rebuilds them."""
    for cache in list(_ALL):
        cache.clear()
