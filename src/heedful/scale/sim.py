"""The streams of ``heedful bench --streams`` replayed by Ray actors on the simulated clock.

One actor per stream owns its clip (it decodes its own frames: images never leave it) and its
simulated loop (:meth:`~heedful.bench.multistream.StreamMix.simulator`); one device actor
(heedful.scale.device) holds the run queue all streams share and, under ``shared``, the one price
of device time. A driver steps the streams in the order of the device's clock
(:meth:`~heedful.bench.multistream.StreamMix.schedule`), each step done before the next, exactly
as the in-process replay does, so the decisions are the same (tests/scale/test_ray.py) and the
difference in time is what Ray costs per frame (docs/scale.md).
"""

from __future__ import annotations

import time
from typing import Any

from heedful.bench.multistream import StreamMix
from heedful.runtime.replay import SimFrame
from heedful.scale.device import RemoteLanes, RemotePrice, device_actor

RAY_POLICIES = ("shared", "independent", "parallel", "interval")  # round robin's turns are the driver's


class SimStream:
    """One stream's simulated loop, inside its actor (module docstring)."""

    def __init__(self, mixed: StreamMix, j: int, policy: str, seed: int | None, device: Any) -> None:
        name, decider = mixed.stream_policy(policy, j, len(mixed.streams), None)
        self.sim = mixed.simulator(j, name, seed, RemoteLanes(device), decider)
        if policy == "shared":
            self.sim.pipe.policy.share_device(RemotePrice(device, wait=True))  # type: ignore[attr-defined]
        self.frames = mixed.frames(j)

    def step(self) -> SimFrame:
        return self.sim.step(next(self.frames))


def replay_on_ray(
    mixed: StreamMix, policy: str, seed: int | None = None
) -> tuple[list[list[SimFrame]], dict]:
    """Every stream of ``mixed`` under ``policy`` by Ray actors: each stream's frames (as
    :meth:`StreamMix.replay` returns them) and the time taken (``wall_s``, ``frames``)."""
    from heedful.scale import ray

    if policy not in RAY_POLICIES:
        raise ValueError(f"on Ray the streams policies are {', '.join(RAY_POLICIES)}, not {policy!r}")
    rt = ray()
    device = device_actor(mixed.budget_ms_per_s if policy == "shared" else None)
    actor = rt.remote(SimStream).options(num_cpus=0)
    streams = [actor.remote(mixed, j, policy, seed, device) for j in range(len(mixed.streams))]
    out: list[list[SimFrame]] = [[] for _ in mixed.streams]
    wall0 = time.perf_counter()
    try:
        for clock, j in mixed.schedule():
            if policy == "shared":
                rt.get(device.advance.remote(clock))
            out[j].append(rt.get(streams[j].step.remote()))
    finally:
        for handle in (*streams, device):
            rt.kill(handle)
    return out, {"wall_s": time.perf_counter() - wall0, "frames": sum(len(f) for f in out)}
