"""Cost profiles: what the benchmark's simulated clock charges for each module run and each frame.

The simulated clock (:mod:`heedful.runtime.replay`) charges modelled costs only, so that two runs
with the same inputs write the same figures whatever the host's load (docs/benchmark.md,
"Repeatable"). A profile gives

- ``detector``: ms per detector run, ``pose``: ms per person crop;
- ``loop``: ms per frame of the scheduling loop's own work (scene analysis, tracking, rewards,
  selection); it delays every run started on the frame and counts in ``total_ms_per_s``;
- ``flow``: ms per box the optical flow carries on a frame (tracking/flow.py), loop work too;
- ``jitter``: the coefficient of variation of a run's cost. With ``jitter > 0`` each run's cost is
  the profile's times a log-normal factor of mean 1 drawn from ``(seed, module, frame)``, so a
  seed fixes every draw and the bench's seeds give the spread a real device's timing adds.

:data:`DEFAULT_PROFILE` is the profile used without ``--costs``: this 2-core machine's quiet medians
(docs/modules.md: YOLOX-Nano 21 ms a frame, MediaPipe Holistic 76 ms a crop), the loop's median
per-frame CPU time over the shared clips' replays (docs/benchmark.md), the flow's 1 ms a box (its
median on the labelled clips' boxes was 0.8 ms at 768x576 and 1.2 ms at 640x480, this machine;
docs/tracking.md), and a jitter of 0.15, the
spread of the traced run times (their interquartile range over the median is 0.1-0.3 on the shared
clips). ``--costs trace`` charges each run the time the trace measured for it instead (not
repeatable across traces recorded on differently loaded machines).
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

MODULE_KEYS = ("detector", "pose")


@dataclass(frozen=True)
class CostProfile:
    """Modelled costs in ms (module docstring); ``detector`` / ``pose`` None: the trace's times."""

    detector: float | None = 21.0
    pose: float | None = 76.0
    loop: float = 1.0
    jitter: float = 0.15
    about: str = ""
    flow: float = 1.0

    def __post_init__(self) -> None:
        for name in ("detector", "pose"):
            value = getattr(self, name)
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if value is not None and not (number and math.isfinite(value) and value > 0):
                raise ValueError(f"cost profile: {name} must be a positive number of ms, got {value!r}")
        for name in ("loop", "flow"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (
                isinstance(value, int | float) and math.isfinite(value) and value >= 0
            ):
                raise ValueError(f"cost profile: {name} must be a number of ms >= 0, got {value!r}")
        if not (isinstance(self.jitter, int | float) and 0 <= self.jitter < 2):
            raise ValueError(
                f"cost profile: jitter (coefficient of variation) must be in [0, 2), got {self.jitter!r}"
            )

    @property
    def module_costs(self) -> dict[str, float]:
        """The fixed module costs the profile sets (the trace modules' nominal costs)."""
        return {k: float(v) for k in MODULE_KEYS if (v := getattr(self, k)) is not None}

    def factor(self, seed: int | None, module: str, index: int) -> float:
        """The jitter factor of ``module``'s run on frame ``index`` under ``seed`` (1 without jitter
        or seed): log-normal with mean 1 and coefficient of variation ``jitter``."""
        if seed is None or self.jitter == 0:
            return 1.0
        sigma2 = math.log1p(self.jitter**2)
        key = zlib.crc32(f"{seed}:{module}:{index}".encode())
        z = float(np.random.default_rng(key).standard_normal())
        return math.exp(math.sqrt(sigma2) * z - sigma2 / 2.0)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


DEFAULT_PROFILE = CostProfile(
    detector=21.0,
    pose=76.0,
    loop=1.0,
    jitter=0.15,
    about=(
        "heedful's default benchmark profile: YOLOX-Nano 21 ms a frame and MediaPipe Holistic 76 ms a "
        "crop (quiet medians on a 2-core x86 VM, docs/modules.md), 1 ms of loop work a frame and 1 ms "
        "a box carried by flow, cost jitter 0.15"
    ),
    flow=1.0,
)


def load_profile(spec: str | None) -> CostProfile:
    """The profile of ``--costs``: None -> :data:`DEFAULT_PROFILE`; ``"trace"`` -> the trace's own
    measured run times (loop and jitter as the default); else a JSON file
    ``{"detector": ms, "pose": ms per crop, "loop": ms per frame, "flow": ms per box, "jitter": cv}`` (or those keys
    under ``"costs_ms"``; missing keys take the default's values)."""
    if spec is None:
        return DEFAULT_PROFILE
    if spec == "trace":
        return CostProfile(
            None,
            None,
            DEFAULT_PROFILE.loop,
            DEFAULT_PROFILE.jitter,
            "the trace's measured times",
            DEFAULT_PROFILE.flow,
        )
    path = Path(spec)
    if not path.is_file():
        raise ValueError(f"cost profile {spec}: no such file (give a JSON profile, or 'trace')")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise ValueError(f"cost profile {spec}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"cost profile {spec}: expected a JSON object")
    costs = data.get("costs_ms", data)
    if not isinstance(costs, dict):
        raise ValueError(f"cost profile {spec}: costs_ms must be a JSON object, got {costs!r}")
    known = {*MODULE_KEYS, "loop", "flow", "jitter"}
    unknown = sorted(k for k in costs if k not in known and k != "about")
    if unknown:
        raise ValueError(f"cost profile {spec}: unknown entries {unknown} (known: {sorted(known)})")
    d = DEFAULT_PROFILE
    try:
        return CostProfile(
            costs.get("detector", d.detector),
            costs.get("pose", d.pose),
            costs.get("loop", d.loop),
            costs.get("jitter", d.jitter),
            str(data.get("about", costs.get("about", spec))),
            costs.get("flow", d.flow),
        )
    except ValueError as exc:
        raise ValueError(f"{spec}: {exc}") from None
