"""Per-thread scratch: mutable working data (Pinocchio ``Data``, ``GeometryData``, coal requests) that a
query fills in one step and reads in the next, so no two threads may share it.

Shared objects (a ``Robot`` loaded by name, a scene's collision checker) hold a ``PerThread`` and each
thread gets its own copy on first use; everything else they hold is read-only after construction.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")


class PerThread(Generic[T]):
    """``scratch.get()``: the calling thread's own value, built by ``build()`` the first time it asks."""

    def __init__(self, build: Callable[[], T]):
        self._build = build
        self._local = threading.local()

    def get(self) -> T:
        try:
            return self._local.value
        except AttributeError:
            value = self._local.value = self._build()
            return value
