"""``heedful bench --streams N``: several camera streams on one simulated device (docs/scale.md).

The given clips are mixed into ``N`` streams (:func:`mix`: stream ``j`` plays clip ``j mod k``;
a clip used more than once is played from starts spread over it, so that its repeats never show
the same frame at the same time), every stream for the same duration. All streams' runs queue on
one device (the simulated clock of ``runtime/replay.py`` with its lanes shared), each stream with
its own loop, tracker and estimates. How the device is shared is the policy:

- ``shared``: heedful on every stream with **one price on device time** for all of them, set by
  one controller on their summed compute toward the total budget
  (:class:`~heedful.scheduler.SharedBudget`): device time goes to the runs with the most expected
  accuracy per device-ms, whichever stream they are on; each stream's age triggers are priced as
  under a device budget (a stale module runs once it is as many times overdue as device time is
  dear), with a floor per stream: past :data:`STREAM_MAX_OVERDUE` times its maximum age
  (``detection.max_age_s``, ``pose.max_age_s``) it runs whatever the price;
- ``independent``: heedful on every stream with its own device budget, the total split equally
  (and the same floor);
- ``round-robin``: the streams take turns: when the device is idle and the budget spent so far
  allows, the stream whose turn it is runs every module (the detector, pose on every tracked
  person), and the turn passes on;
- ``parallel``: every module of every stream re-runs whenever it is free (the device saturated);
- ``interval-N``: DeepStream's inference interval on every stream, ``N`` the interval whose
  expected compute (each run: the detector and a pose crop per reference person) meets the budget.

Each stream is scored as a single clip is (``bench/scoring.py``: box AP and keypoint AP against
its clip's ``always`` trace, over the frames it played), with ``latency_ms_p95``: the 95th
percentile over its runs of the time from the frame's arrival to its result (the queue behind
other streams' runs included); the policy's figures are the mean and worst over streams, and
``total_ms_per_s``: device and loop milliseconds of all streams per second of the mix.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from heedful.bench.costs import CostProfile
from heedful.bench.needs import NeedParams, Needs, compute_needs
from heedful.bench.policies import IntervalPolicy, ParallelPolicy, _AllPeople, _decision
from heedful.bench.run import aggregate, frames_of, simulator
from heedful.bench.scoring import stream_scores
from heedful.bench.trace import Trace
from heedful.config import STREAM_MAX_OVERDUE, Config
from heedful.modules.base import PoseModule
from heedful.policy import HeedfulPolicy, Policy
from heedful.runtime.replay import SimFrame, StreamSimulator
from heedful.scene.objectives import Objective
from heedful.scheduler import SharedBudget
from heedful.types import Frame

STREAM_POLICIES = ("shared", "independent", "round-robin", "parallel", "interval")
COMPARABLE_WITHIN = 0.05  # policies compared at equal total compute: within 5 % of shared's


@dataclass(frozen=True)
class Stream:
    """One stream of a mix: ``clip``'s frames ``start`` .. ``start + frames - 1``."""

    name: str
    clip: str
    start: int
    frames: int

    def to_dict(self) -> dict[str, Any]:
        return {"clip": self.clip, "start": self.start, "frames": self.frames}


def _duration(trace: Trace) -> float:
    step = float(np.median(np.diff(trace.t))) if len(trace) > 1 else 0.0
    return float(trace.t[-1] - trace.t[0]) + step


def mix(traces: dict[str, Trace], n: int) -> list[Stream]:
    """``n`` streams over the clips of ``traces`` (module docstring). Every stream lasts the
    shortest clip's duration, half of it when a clip repeats (its repeats then start at frames
    spread evenly over the rest of the clip)."""
    if n < 1:
        raise ValueError(f"--streams must be >= 1, got {n}")
    if not traces:
        raise ValueError("no clips to mix into streams")
    stems = list(traces)
    counts = {stem: len(range(i, n, len(stems))) for i, stem in enumerate(stems) if i < n}
    repeats = max(counts.values()) > 1
    seconds = min(_duration(traces[stem]) for stem in counts) * (0.5 if repeats else 1.0)
    out = []
    for j in range(n):
        stem = stems[j % len(stems)]
        trace, r = traces[stem], j // len(stems)
        t = trace.t - trace.t[0]
        length = max(int(np.searchsorted(t, seconds - 1e-9, side="left")), 1)
        spare = len(trace) - length
        start = round(r * spare / (counts[stem] - 1)) if counts[stem] > 1 else 0
        out.append(Stream(f"{stem}#{r}" if counts[stem] > 1 else stem, stem, start, length))
    return out


class RoundRobin:
    """The turns of ``round-robin``: a stream may run when it holds the turn, the device is idle
    and the compute spent so far is within the budget's share of the time elapsed."""

    def __init__(self, streams: int, budget_ms_per_s: float, lanes: dict[str, float]) -> None:
        self.streams, self.budget, self.lanes = streams, budget_ms_per_s, lanes
        self.turn, self.spent, self.now = 0, 0.0, 0.0
        self.finished: set[int] = set()

    def due(self, stream: int) -> bool:
        idle = self.lanes.get("device", -np.inf) <= self.now
        return stream == self.turn and idle and self.spent <= self.budget * self.now

    def ran(self, ms: float) -> None:
        self.spent += ms
        self.pass_turn()

    def pass_turn(self) -> None:
        """The next stream that still plays takes the turn."""
        for _ in range(self.streams):
            self.turn = (self.turn + 1) % self.streams
            if self.turn not in self.finished:
                return

    def finish(self, stream: int) -> None:
        self.finished.add(stream)
        if self.turn == stream and len(self.finished) < self.streams:
            self.pass_turn()


class RoundRobinPolicy(_AllPeople):
    """One stream's share of :class:`RoundRobin`: every module on its turn's frame."""

    name = "round-robin"

    def __init__(self, arbiter: RoundRobin, stream: int) -> None:
        self.arbiter, self.stream = arbiter, stream
        self._due_index: int | None = None

    def detector(self, ctx: Any) -> Any:
        due = self.arbiter.due(self.stream)
        self._due_index = ctx.frame.index if due else None
        return _decision("detector", due, self.name, self.pipe.detector.cost_ms)

    def pose_now(self, ctx: Any) -> bool:
        return ctx.frame.index == self._due_index

    def account(self, ctx: Any, charged_ms: dict[str, float]) -> None:
        if self._due_index == ctx.frame.index:
            self.arbiter.ran(float(sum(charged_ms.values())))


def interval_for_budget(
    traces: list[Trace], profile: CostProfile, budget_ms_per_s: float, score_hi: float
) -> int:
    """The inference interval whose expected compute over the streams' clips meets the budget:
    each run costs the detector and one pose crop per confident reference person of the frame."""
    rate = 0.0
    for trace in traces:
        person = trace.class_names[trace.det_class] == "person"
        people = (
            np.add.reduceat((person & (trace.det_score >= score_hi)).astype(float), trace.det_offsets[:-1])
            if len(trace.det_score)
            else np.zeros(len(trace))
        )
        people = np.where(np.diff(trace.det_offsets) > 0, people, 0.0)
        fps = len(trace) / _duration(trace)
        pose_ms = (profile.pose or 0.0) if trace.layout is not None else 0.0
        rate += fps * ((profile.detector or 0.0) + pose_ms * float(np.mean(people)))
    return max(int(round(rate / budget_ms_per_s)), 1)


@dataclass
class StreamMix:
    """Everything the streams' replays need: the mix, each clip's trace and needs, the cost
    profile and the pose modules (one per clip, shared by its repeats)."""

    streams: list[Stream]
    traces: dict[str, Trace]
    profile: CostProfile
    budget_share: float
    base: Config | None = None
    objective: Objective | str | None = "generic"
    params: NeedParams | None = None
    pose_for: Callable[[str], PoseModule | None] | None = None

    def __post_init__(self) -> None:
        if not 0 < self.budget_share <= 1:
            raise ValueError(
                f"the streams' budget must be a share of the device in (0, 1], got {self.budget_share}"
            )
        self.params = self.params or NeedParams()
        if self.base is None:
            self.base = Config(max_overdue=STREAM_MAX_OVERDUE)
        self.needs: dict[str, Needs] = {
            stem: compute_needs(tr, self.params) for stem, tr in self.traces.items()
        }
        self.interval = interval_for_budget(
            [self.traces[s.clip] for s in self.streams],
            self.profile,
            self.budget_ms_per_s,
            self.params.score_hi,
        )

    @property
    def budget_ms_per_s(self) -> float:
        return 1000.0 * self.budget_share

    def policy_name(self, policy: str) -> str:
        return f"interval-{self.interval}" if policy == "interval" else policy

    def replay(self, policy: str, seed: int | None = None) -> list[list[SimFrame]]:
        """Every stream under ``policy`` (:data:`STREAM_POLICIES`) on one device: each stream's frames."""
        if policy not in STREAM_POLICIES:
            raise ValueError(f"unknown streams policy {policy!r}: {', '.join(STREAM_POLICIES)}")
        n = len(self.streams)
        lanes: dict[str, float] = {}
        shared = SharedBudget(self.budget_ms_per_s) if policy == "shared" else None
        turns = RoundRobin(n, self.budget_ms_per_s, lanes) if policy == "round-robin" else None
        sims: list[StreamSimulator] = []
        for j in range(n):
            name, decider = self.stream_policy(policy, j, n, turns)
            sim = self.simulator(j, name, seed, lanes, decider)
            if shared is not None:
                assert isinstance(sim.pipe.policy, HeedfulPolicy)
                sim.pipe.policy.share_device(shared.member())
            sims.append(sim)
        frames = [self.frames(j) for j in range(n)]
        out: list[list[SimFrame]] = [[] for _ in self.streams]
        for clock, j in self.schedule():
            if shared is not None:
                shared.advance(clock)
            if turns is not None:
                turns.now = clock
            out[j].append(sims[j].step(next(frames[j])))
            if turns is not None and len(out[j]) == self.streams[j].frames:
                turns.finish(j)
        return out

    def simulator(
        self, j: int, policy: str, seed: int | None, lanes: Any, decider: Policy | None = None
    ) -> StreamSimulator:
        """Stream ``j``'s simulated loop under the configuration of ``policy`` (a name of the
        single-clip bench: ``heedful``, ``heedful-budget-P``, ...; :meth:`stream_policy`), deciding
        by ``decider`` when given, on the device ``lanes``."""
        stream = self.streams[j]
        trace = self.traces[stream.clip]
        return simulator(
            trace, policy, self.needs[stream.clip], self.base, "shared", self.profile, self.objective,
            seed=seed, pose_module=self.pose_for(stream.clip) if self.pose_for else None,
            decider=decider, lanes=lanes, offset_s=-float(trace.t[stream.start]),
        )  # fmt: skip

    def stream_policy(
        self, policy: str, j: int, n: int, turns: RoundRobin | None
    ) -> tuple[str, Policy | None]:
        """Stream ``j``'s single-clip policy name and decider (None: the name's) under the streams
        policy ``policy`` of ``n`` streams (``turns``: round robin's)."""
        if policy == "shared":
            return "heedful", None
        if policy == "independent":
            return f"heedful-budget-{100.0 * self.budget_share / n:g}", None
        if policy == "round-robin":
            assert turns is not None
            return "round-robin", RoundRobinPolicy(turns, j)
        if policy == "parallel":
            return "parallel", ParallelPolicy()
        return f"interval-{self.interval}", IntervalPolicy(self.interval)

    def frames(self, j: int) -> Iterator[Frame]:
        """Stream ``j``'s frames, decoded from its clip (its images never leave where it runs)."""
        stream = self.streams[j]
        return itertools.islice(
            frames_of(self.traces[stream.clip]), stream.start, stream.start + stream.frames
        )

    def schedule(self) -> Iterator[tuple[float, int]]:
        """``(clock, stream)`` for every frame of every stream, in the order of the device's clock
        (ties: by stream): each stream's frame times from its trace, moved to start at 0."""

        def one(j: int) -> Iterator[tuple[float, int]]:
            stream = self.streams[j]
            t = self.traces[stream.clip].t[stream.start : stream.start + stream.frames]
            for value in (t - t[0]).tolist():
                yield value, j

        return heapq.merge(*(one(j) for j in range(len(self.streams))))

    def score(self, frames: list[list[SimFrame]]) -> dict[str, Any]:
        """Each stream's figures (module docstring) and the mix's: means, worsts, total compute."""
        assert self.params is not None
        per: dict[str, dict[str, Any]] = {}
        total = device = 0.0
        for stream, got in zip(self.streams, frames):
            trace = self.traces[stream.clip]
            scores = stream_scores(got, trace, self.params.score_hi, self.params.conf_min)
            seconds = float(got[-1].t - got[0].t) + (
                float(np.median(np.diff(trace.t))) if len(trace) > 1 else 0.0
            )
            compute = sum(sum(f.run_ms.values()) for f in got)
            loop = sum(f.loop_ms for f in got)
            latency = [ms for f in got for ms in f.run_latency_ms.values()]
            runs: dict[str, int] = {}
            for f in got:
                for m in f.started:
                    runs[m] = runs.get(m, 0) + 1
            per[stream.name] = {
                **stream.to_dict(),
                "stream_ap": scores["stream_ap"],
                "stream_ap_person": scores.get("stream_ap_person"),
                "stream_pose_ap": scores.get("stream_pose_ap"),
                "latency_ms_p95": float(np.percentile(latency, 95)) if latency else None,
                "compute_ms_per_s": compute / seconds,
                "total_ms_per_s": (compute + loop) / seconds,
                "runs": runs,
            }
            total += (compute + loop) / seconds
            device += compute / seconds

        def values(key: str) -> list[float]:
            return [float(v[key]) for v in per.values() if v[key] is not None]

        box, pose, lat = values("stream_ap"), values("stream_pose_ap"), values("latency_ms_p95")
        return {
            "stream_ap_mean": float(np.mean(box)) if box else None,
            "stream_pose_ap_mean": float(np.mean(pose)) if pose else None,
            "stream_ap_worst": min(box) if box else None,
            "stream_pose_ap_worst": min(pose) if pose else None,
            "latency_ms_p95_worst": max(lat) if lat else None,
            "total_ms_per_s": total,
            "compute_ms_per_s": device,
            "per_stream": per,
        }

    def run(self, policy: str, seeds: int = 1) -> dict[str, Any]:
        """``policy`` under every cost-jitter seed (one: no jitter), scored and averaged."""
        runs = [self.score(self.replay(policy, None if seeds == 1 else s)) for s in range(seeds)]
        out = aggregate(runs)
        out["policy"] = self.policy_name(policy)
        return out


def bench_streams(
    mixed: StreamMix, policies: tuple[str, ...] = STREAM_POLICIES, seeds: int = 1, progress: Any = None
) -> dict[str, Any]:
    """The ``streams`` section of results.json: the mix and every policy's figures, each marked
    ``comparable`` when its ``total_ms_per_s`` is within 5 % of the ``shared`` policy's (of the
    budget's, without it): the figures compare at equal total compute only."""
    out: dict[str, Any] = {}
    for policy in policies:
        out[policy] = mixed.run(policy, seeds)
        if progress is not None:
            progress.update(1)
    reference = out["shared"]["total_ms_per_s"] if "shared" in out else None
    for result in out.values():
        if reference is None:  # the device compute against the budget
            ratio = result["compute_ms_per_s"] / mixed.budget_ms_per_s
        else:
            ratio = result["total_ms_per_s"] / reference
        result["comparable"] = bool(abs(ratio - 1.0) <= COMPARABLE_WITHIN)
    return {
        "streams": len(mixed.streams),
        "budget_share": mixed.budget_share,
        "budget_ms_per_s": mixed.budget_ms_per_s,
        "seeds": seeds,
        "mix": {s.name: s.to_dict() for s in mixed.streams},
        "policies": out,
    }


def _f(value: Any, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def streams_markdown(section: dict[str, Any]) -> str:
    """results.md of ``heedful bench --streams N``: the policies side by side, then each stream."""
    pols = section["policies"]
    lines = [
        f"# {section['streams']} streams on one device, {100 * section['budget_share']:g} % of it "
        f"({section['budget_ms_per_s']:g} ms/s) for all",
        "",
        "| policy | total ms/s | device ms/s | box AP mean | box AP worst | pose AP mean | pose AP worst "
        "| p95 latency worst (ms) | at equal compute |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in pols.values():
        lines.append(
            f"| {r['policy']} | {r['total_ms_per_s']:.0f} | {r['compute_ms_per_s']:.0f} | {_f(r['stream_ap_mean'])} "
            f"| {_f(r['stream_ap_worst'])} | {_f(r['stream_pose_ap_mean'])} | {_f(r['stream_pose_ap_worst'])} "
            f"| {_f(r['latency_ms_p95_worst'], 0)} | {'yes' if r['comparable'] else 'no'} |"
        )
    names = list(pols)
    lines += [
        "",
        "Per stream: box AP / pose AP / device ms/s",
        "",
        "| stream | clip frames | " + " | ".join(pols[n]["policy"] for n in names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for stream, mixed in section["mix"].items():
        cells = []
        for n in names:
            v = pols[n]["per_stream"][stream]
            cells.append(f"{_f(v['stream_ap'])} / {_f(v['stream_pose_ap'])} / {v['compute_ms_per_s']:.0f}")
        first = mixed["start"]
        lines.append(f"| {stream} | {first}-{first + mixed['frames'] - 1} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
