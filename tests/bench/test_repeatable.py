"""The benchmark repeats its figures (docs/benchmark.md, "Repeatable"): the simulated clock charges
modelled costs only, so two runs with the same inputs give the same results whatever the loop's
measured time; the cost-jitter seeds give the spread (``ci95``)."""

from __future__ import annotations

import itertools
import json
import time
from typing import Any

import numpy as np
import pytest
from scipy import stats

import heedful.bench.run as bench_run
from heedful.bench.costs import CostProfile
from heedful.bench.metrics import evaluate
from heedful.bench.needs import compute_needs
from heedful.bench.trace import Trace, record_trace
from heedful.io.sources import ArraySource
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.types import Frame

FPS = 30.0
SECONDS = 0.8  # 24 frames
COSTS = CostProfile(detector=30.0, pose=30.0, loop=1.0, jitter=0.15, about="test")
ACTORS = [
    Actor("person", (20, 40), (40, 90), velocity=(50, 0)),
    Actor("person", (220, 60), (36, 80), velocity=(-30, 10), t_in=0.2, t_out=0.6),
    Actor("bottle", (150, 150), (12, 30), class_id=39, t_in=0.1),
]
POLICIES = ("heedful", "parallel", "detect-when-lost-n2")
SWEEPS = {"interval": ["interval-3"]}


@pytest.fixture(scope="module")
def scene() -> tuple[list[Frame], Trace]:
    synthetic = SyntheticScene(width=320, height=240, fps=FPS, actors=ACTORS)
    frames = list(synthetic.frames(SECONDS))
    source = ArraySource([(f.t, f.image) for f in frames], source_fps=FPS, name="repeat")
    trace = record_trace(source, TruthDetector(synthetic), TruthPose(synthetic), progress=False)
    return frames, trace


def _bench(
    scene: tuple[list[Frame], Trace], mp: pytest.MonkeyPatch, seeds: int, frontier: bool = True, **kw: Any
) -> dict[str, Any]:
    frames, trace = scene
    mp.setattr(bench_run, "frames_of", lambda _trace: iter(frames))
    clip, _ = bench_run.bench_trace(
        trace, POLICIES, SWEEPS, costs=kw.pop("costs", COSTS), seeds=seeds, frontier=frontier, **kw
    )
    return clip


def _figures(clip: dict[str, Any]) -> str:
    out = {k: v for k, v in clip.items() if k != "measured"}
    return json.dumps(out, sort_keys=True)


class JumpingClock:
    """A thread CPU clock that jumps by ``step_s`` per call: a wildly loaded, erratic host."""

    def __init__(self, step_s: float) -> None:
        self.step_s, self.calls = step_s, 0
        self._t = itertools.count()

    def __call__(self) -> float:
        self.calls += 1
        return next(self._t) * self.step_s


@pytest.fixture(scope="module")
def reference(scene: tuple[list[Frame], Trace]) -> dict[str, Any]:
    with pytest.MonkeyPatch.context() as mp:
        return _bench(scene, mp, seeds=2)


def test_two_runs_give_the_same_figures(scene: tuple[list[Frame], Trace], reference: dict[str, Any]) -> None:
    with pytest.MonkeyPatch.context() as mp:
        again = _bench(scene, mp, seeds=2)
    assert "oracle-frontier" in reference["curves"] and reference["policies"].keys() == set(POLICIES)
    assert _figures(again) == _figures(reference)
    assert again["measured"].keys() == reference["measured"].keys()
    json.dumps(reference, allow_nan=False)


def test_the_loops_measured_time_does_not_enter(
    scene: tuple[list[Frame], Trace], reference: dict[str, Any]
) -> None:
    clock = JumpingClock(0.5)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(time, "thread_time", clock)  # the pipeline's clock and the simulator's loop clock
        jumpy = _bench(scene, mp, seeds=2)
    assert clock.calls > 100  # the clock was read, every frame
    # it shows where it belongs: in the measured loop time (a 0.5 s jump is 500 ms a call)
    assert jumpy["measured"]["parallel"]["loop_ms_mean"] >= 400.0
    assert reference["measured"]["parallel"]["loop_ms_mean"] < 400.0
    assert _figures(jumpy) == _figures(reference)


def test_one_seed_has_no_interval(scene: tuple[list[Frame], Trace]) -> None:
    with pytest.MonkeyPatch.context() as mp:
        clip = _bench(scene, mp, seeds=1, frontier=False)
    assert clip["seeds"] == 1
    for name, m in clip["policies"].items():
        assert m["ci95"] is None and m["seeds"] == 1, name
    for m in clip["curves"]["interval"]:
        assert m["ci95"] is None
    with pytest.raises(ValueError, match="seeds must be >= 1"):
        bench_run.bench_trace(scene[1], POLICIES, SWEEPS, costs=COSTS, seeds=0)


def test_three_seeds_give_intervals_from_the_jitter(scene: tuple[list[Frame], Trace]) -> None:
    frames, trace = scene
    with pytest.MonkeyPatch.context() as mp:
        clip = _bench(scene, mp, seeds=3, frontier=False)
    assert clip["seeds"] == 3
    t = float(stats.t.ppf(0.975, 2))
    needs = compute_needs(trace)
    for name in POLICIES:
        m = clip["policies"][name]
        assert m["seeds"] == 3 and isinstance(m["ci95"], dict) and m["ci95"], name
        assert "stream_ap" in m["ci95"] and "total_ms_per_s" in m["ci95"]
        assert all(v >= 0 for v in m["ci95"].values())
        # the seeds' jitter moves the compute: the interval is the spread of the three seeds' figures
        per_seed = [
            evaluate(
                bench_run.replay(trace, name, needs, costs=COSTS, frames=iter(frames), seed=s), trace, needs
            )["total_ms_per_s"]
            for s in range(3)
        ]
        assert len(set(per_seed)) > 1, f"{name}: the jitter changed nothing between seeds"
        assert m["total_ms_per_s"] == pytest.approx(np.mean(per_seed))
        assert m["ci95"]["total_ms_per_s"] == pytest.approx(t * np.std(per_seed, ddof=1) / np.sqrt(3))
        assert m["ci95"]["total_ms_per_s"] > 0
    # without jitter the seeds agree: no spread
    with pytest.MonkeyPatch.context() as mp:
        flat = _bench(scene, mp, seeds=3, frontier=False, costs=CostProfile(30.0, 30.0, 1.0, 0.0, "flat"))
    for name in POLICIES:
        assert all(v == pytest.approx(0.0, abs=1e-9) for v in flat["policies"][name]["ci95"].values()), name
