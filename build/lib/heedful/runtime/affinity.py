"""Thread CPU affinity, for keeping a short guarded module call on the loop's CPU.

A module call with a deadline runs on the guard's thread while the loop's thread waits
(modules/guard.py). Across two CPUs every such call wakes one thread from another CPU and back,
and on the development VM the loop's own work then runs about a third slower (measured in
docs/reliability.md, "What the guard's thread costs"). For a call expected to be short, the guard
pins its thread and the waiting loop thread to the CPU the loop is on for the call, then gives
the loop thread its mask back: the handoff becomes a switch on one CPU. Linux only (elsewhere
every function here reports that it cannot, and nothing is pinned).
"""

from __future__ import annotations

import ctypes
import logging
import os
from typing import Any

logger = logging.getLogger(__name__)


def _load_getcpu() -> Any:
    if not hasattr(os, "sched_setaffinity"):
        return None
    try:
        getcpu = ctypes.CDLL(None).sched_getcpu
    except (OSError, AttributeError):
        return None
    getcpu.restype = ctypes.c_int
    getcpu.argtypes = []
    return getcpu


_GETCPU = _load_getcpu()
SUPPORTED = _GETCPU is not None


def current_cpu() -> int | None:
    """The CPU the calling thread runs on (None where that cannot be known)."""
    if _GETCPU is None:
        return None
    cpu = int(_GETCPU())
    return cpu if cpu >= 0 else None


def mask(tid: int = 0) -> set[int] | None:
    """The CPUs thread ``tid`` (0: the calling thread) may run on (None where unsupported)."""
    if not SUPPORTED:
        return None
    try:
        return set(os.sched_getaffinity(tid))
    except OSError:
        return None


def set_mask(tid: int, cpus: set[int]) -> bool:
    """Let thread ``tid`` (0: the calling thread) run on ``cpus`` only; False when refused (the
    thread has ended, a container's cpuset excludes them, or the platform has no affinity)."""
    if not SUPPORTED:
        return False
    try:
        os.sched_setaffinity(tid, cpus)
    except OSError as exc:
        logger.debug("could not set the CPU affinity of thread %d to %s: %s", tid, sorted(cpus), exc)
        return False
    return True
