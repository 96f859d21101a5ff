"""Policies replayed side by side: one worker process per core, each with the clip's context.

A bench replays dozens of policies (and the oracle's candidate schedules) over one trace, each
independent of the others, and on a real pose model most of a replay is model time on crops not
yet cached. :class:`Runner` farms the replays to worker processes (``spawn``: no model, thread or
SQLite handle is inherited), each given the clip's context once; results come back in job order,
so the figures do not depend on which worker finished first. The crop cache is one SQLite file the
workers share (its outputs are deterministic, so a crop computed twice is stored twice the same).
``workers=1`` runs every job in this process, with no pickling.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any, Protocol


class Context(Protocol):
    """What a worker holds: ``run(*job)`` replays one job; ``close()`` releases its handles."""

    def run(self, *job: Any) -> Any: ...

    def close(self) -> None: ...


_CONTEXT: Context | None = None  # the worker process's own copy


def _init(context: Context) -> None:
    global _CONTEXT
    _CONTEXT = context


def _call(job: tuple[Any, ...]) -> Any:
    assert _CONTEXT is not None, "pool worker used before its initializer ran"
    return _CONTEXT.run(*job)


def check_workers(workers: object) -> int:
    """``workers`` if it is an integer >= 1, else ValueError naming it."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    return workers


def default_workers() -> int:
    """One worker per core this process may use (at least 1)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


class Runner:
    """Runs jobs on ``context`` in ``workers`` processes (1: in this process)."""

    def __init__(self, context: Context, workers: int = 1) -> None:
        self.context = context
        self.workers = check_workers(workers)
        self._pool: ProcessPoolExecutor | None = None

    def map(self, jobs: Sequence[tuple[Any, ...]], done: Callable[[], None] | None = None) -> list[Any]:
        """The results of ``jobs``, in their order; ``done()`` is called as each one finishes."""
        if self.workers == 1 or len(jobs) <= 1:
            out = []
            for job in jobs:
                out.append(self.context.run(*job))
                if done is not None:
                    done()
            return out
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init,
                initargs=(self.context,),
            )
        futures: list[Future[Any]] = [self._pool.submit(_call, job) for job in jobs]
        if done is not None:
            for f in futures:
                f.add_done_callback(lambda _f: done())
        return [f.result() for f in futures]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        self.context.close()

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
