"""Streams scaled out on Ray (extra ``ray``; docs/scale.md): ``heedful serve``.

- :mod:`heedful.scale.device`: the device actor, one per device: its run queue (the simulated
  clock's lanes) and its one price on device time (:class:`~heedful.scheduler.SharedBudget`);
- :mod:`heedful.scale.sim`: the streams of ``heedful bench --streams`` replayed by Ray actors on the
  simulated clock (the same decisions as in one process: a test holds them equal);
- :mod:`heedful.scale.serve`: live streams, an actor each that owns its source (frames never cross
  the network), priced by the device actor, added and removed while running, their state over
  Ray Serve's HTTP endpoint (localhost by default) and from ``heedful serve --status``.

Ray is the engine: no process pool or RPC of heedful's own. :func:`ray` imports it with Ray's usage
statistics off (``RAY_USAGE_STATS_ENABLED=0``, set before Ray starts).
"""

from __future__ import annotations

import os
from types import ModuleType

from heedful.interop import require


def ray() -> ModuleType:
    """The ``ray`` package, usage statistics off; :class:`~heedful.interop.MissingExtra` without it."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    return require("ray", "ray", "scaling out on Ray")


def init(address: str | None = None, num_cpus: int | None = None) -> ModuleType:
    """Ray started (or joined at ``address``, e.g. ``auto`` or ``ray://head:10001``) once per process:
    the dashboard off, the workers' logs kept out of heedful's console."""
    rt = ray()
    if not rt.is_initialized():
        kwargs: dict = {"include_dashboard": False, "log_to_driver": False}
        if address:
            kwargs["address"] = address
        else:
            kwargs["num_cpus"] = num_cpus
        rt.init(**kwargs)
    return rt
