"""The device actor: one per device, shared by every stream that runs on it (docs/scale.md).

It holds what several streams must see alike: the device's run queue (when each lane is next
free, the simulated clock's ``lanes``: runtime/replay.py) and its one price on device time
(:class:`~heedful.scheduler.SharedBudget`: every stream's policy charges what it started and reads
the price back). Streams reach it through :class:`RemoteLanes` and :class:`RemotePrice`, which
give a stream's simulator and policy the interfaces they use in one process.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, MutableMapping
from typing import Any

from heedful.scheduler import SharedBudget


class Device:
    """The device's state (module docstring); made a Ray actor by :func:`device_actor`.
    ``budget_ms_per_s``: the total budget of its streams (None: no shared price); ``live``: step
    the price on the wall clock (else on the clock :meth:`advance` is given)."""

    def __init__(self, budget_ms_per_s: float | None = None, live: bool = False) -> None:
        clock = time.monotonic if live else None
        self.budget = None if budget_ms_per_s is None else SharedBudget(budget_ms_per_s, clock=clock)
        self.free_at: dict[str, float] = {}
        self.charged_ms = 0.0

    def get_free(self, lane: str, default: float) -> float:
        return self.free_at.setdefault(lane, default)

    def set_free(self, lane: str, t: float) -> None:
        self.free_at[lane] = float(t)

    def lanes(self) -> list[str]:
        return list(self.free_at)

    def advance(self, t: float) -> None:
        if self.budget is not None:
            self.budget.advance(t)

    def charge(self, ms: float) -> float:
        """A stream started ``ms`` of runs: the price of device time (1 without a budget)."""
        self.charged_ms += float(ms)
        return self.budget.charge(ms) if self.budget is not None else 1.0

    def state(self) -> dict[str, Any]:
        return {
            "budget_ms_per_s": None if self.budget is None else self.budget.controller.target_ms_per_s,
            "price": None if self.budget is None else self.budget.price,
            "charged_ms": self.charged_ms,
        }


def device_actor(budget_ms_per_s: float | None = None, live: bool = False, name: str | None = None) -> Any:
    """A :class:`Device` as a Ray actor (``name``: a named actor others can look up)."""
    from heedful.scale import ray

    rt = ray()
    options: dict[str, Any] = {"num_cpus": 0}
    if name:
        options |= {"name": name, "get_if_exists": True}
    return rt.remote(Device).options(**options).remote(budget_ms_per_s, live)


class RemoteLanes(MutableMapping[str, float]):
    """The simulator's ``lanes`` mapping, kept by the device actor: every read and write is a call
    that returns only once done, so that streams stepped one after another see each other's runs."""

    def __init__(self, device: Any) -> None:
        from heedful.scale import ray

        self.device, self._ray = device, ray()

    def __getitem__(self, lane: str) -> float:
        return float(self._ray.get(self.device.get_free.remote(lane, float("-inf"))))

    def __setitem__(self, lane: str, t: float) -> None:
        self._ray.get(self.device.set_free.remote(lane, t))

    def setdefault(self, lane: str, default: float | None = None) -> float:
        return float(
            self._ray.get(self.device.get_free.remote(lane, float("-inf") if default is None else default))
        )

    def __delitem__(self, lane: str) -> None:
        raise TypeError("a device's lanes are never removed")

    def __iter__(self) -> Iterator[str]:
        return iter(self._ray.get(self.device.lanes.remote()))

    def __len__(self) -> int:
        return len(self._ray.get(self.device.lanes.remote()))


class RemotePrice:
    """A stream policy's price of device time, the device actor's (``update(dt, ms) -> price``, as
    :class:`~heedful.scheduler.BudgetController`). ``wait``: each charge waits for the price it
    returns (the simulated clock: the same decisions as in one process); else (live) the charge
    is sent and the price last received is used, so that a frame never waits on the device actor."""

    def __init__(self, device: Any, wait: bool = True) -> None:
        from heedful.scale import ray

        self.device, self.wait, self._ray = device, wait, ray()
        self.price = 1.0
        self._pending: Any = None

    def update(self, dt: float, ms_used: float) -> float:
        if self.wait:
            self.price = float(self._ray.get(self.device.charge.remote(ms_used)))
            return self.price
        if self._pending is not None:
            ready, _ = self._ray.wait([self._pending], timeout=0)
            if ready:
                self.price = float(self._ray.get(self._pending))
                self._pending = None
        if ms_used > 0 or self._pending is None:
            ref = self.device.charge.remote(ms_used)
            if self._pending is None:
                self._pending = ref
        return self.price
