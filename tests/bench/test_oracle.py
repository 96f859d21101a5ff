"""The clairvoyant ``oracle-frontier`` (heedful.bench.oracle): schedules replay their policy's stream
exactly, the frontier dominates every policy, and the hindsight values of runs by hand."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from hand_traces import make_trace, pose_in

import heedful.bench.run as bench_run
from heedful.bench.costs import CostProfile
from heedful.bench.frontier import envelope_at
from heedful.bench.metrics import evaluate
from heedful.bench.needs import NeedParams, Needs, compute_needs
from heedful.bench.oracle import PRUNE, Schedule, detector_values, pose_values, pruned
from heedful.bench.scoring import stream_scores
from heedful.bench.trace import Trace, record_trace
from heedful.io.sources import ArraySource
from heedful.layouts import COCO17
from heedful.runtime.replay import SimFrame
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.types import Frame

FPS = 30.0
SECONDS = 1.5  # 45 frames
COSTS = CostProfile(detector=30.0, pose=30.0, loop=1.0, jitter=0.15, about="test")
# a person walking across, a second one entering at 0.4 s and leaving at 1.2 s, a bottle appearing
ACTORS = [
    Actor("person", (20, 40), (40, 90), velocity=(50, 0)),
    Actor("person", (220, 60), (36, 80), velocity=(-30, 10), t_in=0.4, t_out=1.2),
    Actor("bottle", (150, 150), (12, 30), class_id=39, t_in=0.3),
]
# the metrics that read what a policy *wanted* (not what ran): a schedule wants exactly what ran
WANTED_KEYS = ("keyframe_accuracy", "person_keyframe_accuracy")


class Scene:
    def __init__(self) -> None:
        self.scene = SyntheticScene(width=320, height=240, fps=FPS, actors=ACTORS)
        self.frames: list[Frame] = list(self.scene.frames(SECONDS))
        source = ArraySource([(f.t, f.image) for f in self.frames], source_fps=FPS, name="oracle")
        self.trace: Trace = record_trace(
            source, TruthDetector(self.scene), TruthPose(self.scene), progress=False
        )
        self.needs: Needs = compute_needs(self.trace)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene()


def _replay(s: Scene, policy: str, seed: int | None, schedule: Schedule | None = None) -> list[SimFrame]:
    return bench_run.replay(
        s.trace, policy, s.needs, costs=COSTS, frames=iter(s.frames), seed=seed, schedule=schedule
    )


def _metrics(s: Scene, frames: list[SimFrame]) -> dict[str, Any]:
    p = s.needs.params
    m = evaluate(frames, s.trace, s.needs)
    m.update(stream_scores(frames, s.trace, p.score_hi, p.conf_min))
    return m


def _frame_state(f: SimFrame) -> dict[str, Any]:
    """What a frame of a stream holds: what started, arrived, the clock's charges, tracks and poses."""
    poses = f.record.poses
    return {
        "index": f.index,
        "t": f.t,
        "started": f.started,
        "arrived": f.arrived,
        "pose_started": f.pose_started,
        "run_ms": f.run_ms,
        "age_ms": f.age_ms,
        "pose_age_ms": f.pose_age_ms,
        "loop_ms": f.loop_ms,
        "tracks": f.record.tracks,
        "poses": None
        if poses is None
        else [poses.xy.tolist(), poses.confidence.tolist(), poses.track_id.tolist(), poses.box.tolist()],
    }


def _dump(x: Any) -> str:
    return json.dumps(x, sort_keys=True, default=repr)


# -- (a) a policy's own schedule replays its stream exactly ------------------------------------------


@pytest.mark.parametrize("policy", ["heedful", "parallel", "interval-3", "diff-0.02", "detect-when-lost-n4"])
def test_a_schedule_replays_its_policy_exactly(scene: Scene, policy: str) -> None:
    seed = 1  # jitter on: the schedule must be replayed under the same cost draws
    online = _replay(scene, policy, seed)
    schedule = Schedule.of(online, policy)
    assert schedule.config_of == policy
    assert 2 <= len(schedule.detector) < len(online) and schedule.pose  # a real schedule, not all/none
    assert schedule.detector == {f.index for f in online if "detector" in f.started}
    assert schedule.pose == {f.index: tuple(f.pose_started) for f in online if "pose" in f.started}

    again = _replay(scene, policy, seed, schedule)
    # it is the schedule that decided: the detector is asked exactly on its frames
    for f in again:
        det = f.record.decisions["detector"]
        assert det.run == (f.index in schedule.detector)
        if det.run:
            assert det.g1_reason == "scheduled"
        assert f.wanted == f.started  # it wants only what runs
    assert len(again) == len(online)
    for a, b in zip(online, again, strict=True):
        assert _dump(_frame_state(a)) == _dump(_frame_state(b)), f"{policy}: frame {a.index} differs"
    m_online, m_again = _metrics(scene, online), _metrics(scene, again)
    assert set(m_online) == set(m_again)
    for key in WANTED_KEYS:
        m_online.pop(key), m_again.pop(key)
    assert _dump(m_online) == _dump(m_again)


def test_a_schedule_drives_the_replay(scene: Scene) -> None:
    """The control: a schedule with runs removed gives another stream (the replay follows it)."""
    online = _replay(scene, "parallel", 1)
    schedule = Schedule.of(online, "parallel")
    late = sorted(schedule.detector)[len(schedule.detector) // 2 :]
    cut = schedule.without(set(late), set())
    assert cut.detector == schedule.detector - set(late) and cut.pose == schedule.pose
    frames = _replay(scene, "parallel", 1, cut)
    ran = {f.index for f in frames if "detector" in f.started}
    assert ran == cut.detector
    assert _metrics(scene, frames)["runs"]["detector"] == len(cut.detector)
    assert _dump([_frame_state(f) for f in frames]) != _dump([_frame_state(f) for f in online])


def test_a_schedule_starts_pose_on_its_people_only(scene: Scene) -> None:
    online = _replay(scene, "parallel", None)
    schedule = Schedule.of(online, "parallel")
    two = {k: ids for k, ids in schedule.pose.items() if len(ids) >= 2}
    assert two  # the second person is tracked on some pose runs
    k0 = min(two)
    keep_one = Schedule(schedule.detector, {**schedule.pose, k0: two[k0][:1]}, "parallel")
    frames = _replay(scene, "parallel", None, keep_one)
    assert frames[k0].pose_started == list(two[k0][:1])
    assert [f.pose_started for f in frames[:k0]] == [f.pose_started for f in online[:k0]]


# -- (b) the frontier dominates every policy ---------------------------------------------------------

POLICIES = ("heedful", "parallel", "detect-when-lost-n4")
SWEEPS = {"interval": ["interval-2", "interval-5"], "diff": ["diff-0.02"]}
AXES = ("stream_ap", "stream_ap_person", "stream_pose_ap")


@pytest.fixture(scope="module")
def clip(scene: Scene) -> dict[str, Any]:
    with pytest.MonkeyPatch.context() as mp:
        # the clip is not on disk: bench_trace decodes its frames through frames_of
        mp.setattr(bench_run, "frames_of", lambda trace: iter(scene.frames))
        result, _ = bench_run.bench_trace(scene.trace, POLICIES, SWEEPS, costs=COSTS, seeds=2)
    return result


def _all_points(clip: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    out = list(clip["policies"].items())
    for family, points in clip["curves"].items():
        if family != "oracle-frontier":
            out += [(p["policy"], p) for p in points]
    return out


def test_the_frontier_dominates_every_policy_and_sweep_point(clip: dict[str, Any]) -> None:
    frontier = clip["curves"]["oracle-frontier"]
    assert frontier
    points = _all_points(clip)
    assert {name for name, _ in points} == {*POLICIES, *(q for v in SWEEPS.values() for q in v)}
    for axis in AXES:
        front = [(c["total_ms_per_s"], c[axis], 0.0) for c in frontier if c.get(axis) is not None]
        assert front
        for name, m in points:
            assert m[axis] is not None
            env = envelope_at(front, m["total_ms_per_s"])
            assert env is not None
            assert env[0] >= m[axis] - 1e-9, f"{name} is above the oracle frontier on {axis}"


def test_the_frontier_points(clip: dict[str, Any]) -> None:
    frontier = clip["curves"]["oracle-frontier"]
    keys = set(clip["policies"]["heedful"])
    assert {"stream_ap", "stream_pose_ap", "total_ms_per_s", "ci95", "seeds"} <= keys
    for c in frontier:
        assert set(c) == keys | {"policy", "budget_ms_per_s"}
        assert c["budget_ms_per_s"] == c["total_ms_per_s"]
        assert c["policy"].startswith("schedule:") and c["seeds"] == 2 and c["ci95"] is not None
    xs = [c["total_ms_per_s"] for c in frontier]
    assert xs == sorted(xs)
    # every point is on the Pareto front of at least one axis
    for c in frontier:
        assert any(
            not any(
                o is not c and o["total_ms_per_s"] <= c["total_ms_per_s"] and o[a] > c[a] for o in frontier
            )
            for a in AXES
        )
    # the search went beyond the policies' own schedules: some pruned schedule is on the frontier
    labels = {f"{m}-{s:g}" for m in ("det", "pose", "both") for s in PRUNE}
    assert any(c["policy"].rsplit(":", 1)[-1] in labels for c in frontier)
    # a seed schedule on the frontier carries its policy's figures (it replays to them exactly)
    by_name = dict(_all_points(clip))
    for c in frontier:
        name = c["policy"].removeprefix("schedule:")
        if name in by_name:
            for axis in (*AXES, "total_ms_per_s"):
                assert c[axis] == by_name[name][axis]
    assert clip["measured"]["oracle_frontier_s"] > 0
    json.dumps(clip["curves"], allow_nan=False)


# -- (c) hindsight values and pruning, by hand ----------------------------------------------------------

A = (0.0, 0.0, 100.0, 200.0)
A_MOVED = (30.0, 0.0, 130.0, 200.0)  # IoU(A, A_MOVED) = 70 / 130 < box_tol 0.75: moved
A_NUDGED = (10.0, 0.0, 110.0, 200.0)  # IoU = 90 / 110 >= 0.75: not moved
C = (300.0, 300.0, 320.0, 340.0)
C_MOVED = (310.0, 300.0, 330.0, 340.0)  # IoU = 200 / 600: moved
D = (400.0, 300.0, 420.0, 340.0)
P = NeedParams()


def _box_trace() -> Trace:
    person, bottle = (A, 0.9, "person"), (C, 0.8, "bottle")
    return make_trace(
        [
            {"dets": [person, bottle]},  # 0
            {"dets": [person, bottle]},  # 1: nothing changed
            {"dets": [(A_NUDGED, 0.9, "person"), bottle]},  # 2: nudged, within tolerance
            {"dets": [(A_MOVED, 0.9, "person"), bottle]},  # 3: the person moved (vs 2: 50/150)
            {"dets": [(A_MOVED, 0.9, "person"), (C_MOVED, 0.8, "bottle"), (D, 0.9, "cup")]},  # 4
            {"dets": [(A_MOVED, 0.9, "person"), (C_MOVED, 0.8, "bottle"), (D, 0.2, "cup")]},  # 5: faint
            {"dets": [(A_MOVED, 0.9, "person"), (C_MOVED, 0.8, "cup")]},  # 6: the bottle is a cup now
        ],
        layout=None,
    )


def test_detector_values_by_hand() -> None:
    trace = _box_trace()
    v = detector_values(trace, list(range(7)), P)
    assert v[0] == np.inf  # the first run
    assert v[1] == 0.0 and v[2] == 0.0  # unchanged; nudged within box_tol
    assert v[3] == 2.0  # one moved box: without a partner in the new frame, and in the old one
    assert v[4] == 3.0  # the bottle moved (2), the cup appeared (1)
    assert v[5] == 1.0  # the cup is below score_hi: it left
    assert v[6] == 2.0  # same box, another class: the bottle left and a cup appeared
    # each run is valued against the previous run of the list, not the previous frame
    assert detector_values(trace, [0, 4], P) == {0: np.inf, 4: 5.0}  # person + bottle moved, cup
    assert detector_values(trace, [4, 0], P) == {0: np.inf, 4: 5.0}  # sorted
    assert detector_values(trace, [1, 3], P) == {1: np.inf, 3: 2.0}
    # a looser tolerance: the nudge of frame 2 counts as a move; a stricter one, the move of 3 does not
    assert detector_values(trace, [1, 2], NeedParams(box_tol=0.9))[2] == 2.0
    assert detector_values(trace, [2, 3], NeedParams(box_tol=0.3))[3] == 0.0
    # the score threshold: the faint cup counts with score_hi 0.1
    assert detector_values(trace, [4, 5], NeedParams(score_hi=0.1))[5] == 0.0


def _oks(xy: np.ndarray, ref: np.ndarray, area: float) -> float:
    """COCO's OKS over every keypoint, by its formula."""
    var = (2 * COCO17.sigma_array) ** 2
    d2 = ((xy - ref) ** 2).sum(axis=1)
    return float(np.mean(np.exp(-d2 / var / (area + np.spacing(1)) / 2)))


def _pose_trace() -> Trace:
    def crop(tid: int, box: tuple[float, ...], shift: tuple[float, float] = (0.0, 0.0), conf: float = 0.9):  # type: ignore[no-untyped-def]
        return (box, tid, *pose_in(box, conf, shift))

    return make_trace(
        [
            {"crops": [crop(1, A)]},  # 0
            {"crops": [crop(1, A)]},  # 1: the same pose
            {"crops": [crop(1, A, (20.0, 0.0))]},  # 2: moved by 20 px
            {"crops": [crop(1, A, (20.0, 0.0)), crop(2, C)]},  # 3: person 2 appears
            {"crops": [crop(2, C), crop(1, A, conf=0.1)]},  # 4: person 1's pose is empty (nobody)
        ]
    )


def test_pose_values_by_hand() -> None:
    trace = _pose_trace()
    v = pose_values(trace, list(range(5)), P)
    xy, _ = pose_in(A)
    moved, _ = pose_in(A, shift=(20.0, 0.0))
    assert v[0] == np.inf
    assert v[1] == pytest.approx(0.0, abs=1e-12)
    assert v[2] == pytest.approx(1.0 - _oks(moved, xy, 100.0 * 200.0))
    assert 0.05 < v[2] < 1.0
    assert v[3] == pytest.approx(1.0)  # the same pose for 1, a new person
    assert v[4] == pytest.approx(1.0)  # person 2 the same, person 1 gone
    assert pose_values(trace, [1, 3], P)[3] == pytest.approx(1.0 - _oks(moved, xy, 20000.0) + 1.0)


def _value_trace(layout: str | None = "coco17") -> Trace:
    """Eight frames whose detector values (against the previous frame) are known: the person's box
    (and pose) moves by 60 px on the frames of MOVED and stays put on the others."""
    frames = []
    x = 0.0
    for k in range(8):
        if k in MOVED:
            x += 60.0
        box = (x, 0.0, x + 100.0, 200.0)
        crops = [(box, 1, *pose_in(box))] if layout is not None else []
        frames.append({"dets": [(box, 0.9, "person")], "crops": crops})
    return make_trace(frames, layout=layout)


MOVED = {2, 5, 6}


def test_pruned_drops_the_lowest_valued_share_and_never_the_first_run() -> None:
    trace = _value_trace()
    schedule = Schedule(frozenset(range(8)), {k: (1,) for k in range(8)}, "parallel")
    dv = detector_values(trace, sorted(schedule.detector), P)
    assert dv == {0: np.inf, **{k: 2.0 if k in MOVED else 0.0 for k in range(1, 8)}}
    variants = dict(pruned(schedule, trace, P))
    assert list(variants) == [f"{m}-{s:g}" for s in PRUNE for m in ("det", "pose")] + [f"both-{PRUNE[-1]:g}"]
    # 8 runs: 0.25 -> the 2 lowest (frames 1, 3: value 0, ties by frame), 0.5 -> 4 (1, 3, 4, 7)
    expected_drop = {0.25: {1, 3}, 0.5: {1, 3, 4, 7}}
    assert tuple(expected_drop) == PRUNE
    for share, drop in expected_drop.items():
        det, pose = (variants[f"{m}-{share:g}"] for m in ("det", "pose"))
        assert det.detector == schedule.detector - drop and det.pose == schedule.pose
        assert 0 in det.detector and 0 in pose.pose
        assert pose.detector == schedule.detector
        assert set(pose.pose) == set(schedule.pose) - drop  # the moved poses have value ~1 each
        assert all(v.config_of == "parallel" for v in (det, pose))
    both, det, pose = variants["both-0.5"], variants["det-0.5"], variants["pose-0.5"]
    assert both.detector == det.detector and both.pose == pose.pose and both.config_of == "parallel"
    assert 0 in both.detector and 0 in both.pose
    # a trace without a pose module prunes the detector only
    boxes = _value_trace(layout=None)
    only = pruned(Schedule(schedule.detector, {}, "interval-2"), boxes, P)
    assert [label for label, _ in only] == [f"det-{s:g}" for s in PRUNE]
    assert [v.detector for _, v in only] == [schedule.detector - drop for drop in expected_drop.values()]


@pytest.mark.parametrize("runs", [1, 2])
def test_pruned_keeps_the_first_run_of_a_short_schedule(runs: int) -> None:
    trace = _value_trace()
    frames = frozenset({0, 2}) if runs == 2 else frozenset({0})
    schedule = Schedule(frames, {k: (1,) for k in frames}, "detect-when-lost")
    for label, variant in pruned(schedule, trace, P):
        assert 0 in variant.detector and 0 in variant.pose, label
