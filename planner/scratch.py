"""Per-thread scratch: mutable working data (Pinocchio ``Data``, ``GeometryData``, coal requests) that a
query fills in one step and reads in the next, so no two threads may share it.

Shared objects (a ``Robot`` loaded by name, a scene's collision checker) hold a ``PerThread`` and each
thread gets its own copy on first use; everything else they hold is read-only after construction.
"""

from __future__ import annotations

import threading
import types
import weakref
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")


class PerThread(Generic[T]):
    """``scratch.get()``: the calling thread's own value, built by ``build()`` the first time it asks.

    A bound method (``PerThread(self._new_scratch)``) is held weakly: held strongly, owner and scratch would form
    a reference cycle, and every scene checker a solve made (its Pinocchio ``GeometryData`` and broad phase
    included) would wait for the cyclic collector instead of going when its last reference does. The soak
    (``planner bench soak``) grew 250 MB over 2,000 solves that way."""

    def __init__(self, build: Callable[[], T]):
        self._build: Callable[[], Callable[[], T] | None] = (
            weakref.WeakMethod(build)
            if isinstance(getattr(build, "__func__", None), types.FunctionType)
            else lambda: build
        )
        self._local = threading.local()

    def get(self) -> T:
        try:
            return self._local.value
        except AttributeError:
            build = self._build()
            if build is None:  # only reachable through the owner, so never while it is alive
                raise ReferenceError("PerThread: the object whose method builds the scratch is gone") from None
            value = self._local.value = build()
            return value
