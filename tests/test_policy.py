"""Per-person pose decisions (the heedful policy) against the whole-frame decision."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.bench.trace import record_trace
from heedful.bench.trace_modules import TraceDetector, TracePose
from heedful.config import Config, PoseRewardParams
from heedful.pipeline import Pipeline
from heedful.policy import HeedfulPolicy
from heedful.runtime.replay import StreamSimulator
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose


def _people_scene() -> SyntheticScene:
    return SyntheticScene(
        actors=[
            Actor("person", (60, 120), (80, 200), (0.0, 0.0), color=(200, 70, 70)),
            Actor("person", (250, 100), (80, 210), (90.0, 0.0), color=(70, 200, 70)),
            Actor("person", (420, 140), (70, 190), (-70.0, 10.0), color=(70, 70, 200)),
        ]
    )


@pytest.mark.parametrize("variant", ["heedful", "paper"])
@pytest.mark.parametrize("pose_mode", ["person", "frame"])
def test_per_person_gains_sum_to_the_frame_gain(variant: str, pose_mode: str) -> None:
    scene = _people_scene()
    pipe = Pipeline(TruthDetector(scene), TruthPose(scene), Config(variant=variant, pose_mode=pose_mode))
    checked = 0
    for frame in scene.frames(2.0):
        dec = pipe.step(frame).decisions["pose"]
        if dec.per_target:
            total = sum(v["gain"] for v in dec.per_target.values())
            assert total == pytest.approx(dec.gain, rel=1e-9, abs=1e-9)
            checked += 1
    assert checked > 10


def test_per_person_gains_equal_the_frame_policys_gains() -> None:
    """The same scene state gives the same per-person terms whichever mode decides."""
    scene = _people_scene()
    frames = list(scene.frames(1.0))
    person = Pipeline(TruthDetector(scene), TruthPose(scene), Config(pose_mode="person"))
    frame_mode = Pipeline(TruthDetector(scene), TruthPose(scene), Config(pose_mode="frame"))
    first_p, first_f = person.step(frames[0]), frame_mode.step(frames[0])
    gp = {k: v["gain"] for k, v in first_p.decisions["pose"].per_target.items()}
    gf = {k: v["gain"] for k, v in first_f.decisions["pose"].per_target.items()}
    assert gp == pytest.approx(gf)


def test_person_who_appears_is_selected_on_that_frame() -> None:
    scene = SyntheticScene(
        actors=[
            Actor("person", (60, 120), (80, 200)),
            Actor("person", (400, 120), (80, 200), t_in=1.0, color=(60, 200, 90)),
        ]
    )
    pipe = Pipeline(TruthDetector(scene), TruthPose(scene), Config(pose_mode="person"))
    for frame in scene.frames(2.0):
        rec = pipe.step(frame)
        new = [int(k) for k, v in rec.decisions["pose"].per_target.items() if v["g1"]]
        if frame.t >= 1.0 and len(rec.tracks) == 2 and new:
            assert set(new) <= set(rec.pose_targets)
            assert rec.decisions["pose"].per_target[new[0]]["run"]
            break
    else:
        pytest.fail("the second person was never selected on the frame it appeared")
    assert np.isfinite(rec.decisions["pose"].gain)


def _entering_gains(reshape_var: float) -> list[float]:
    """The pose gain of a person walking in from the left edge (its box grows by extent for 2 s,
    detected on every frame), posed once when it appears (the price is prohibitive afterwards),
    articulation drift off."""
    from heedful.config import PoseRewardParams

    scene = SyntheticScene(actors=[Actor("person", (-80.0, 120.0), (80, 200), (40.0, 0.0))])
    pose = PoseRewardParams(reshape_var=reshape_var, max_age_s=None, drift_moving=0.0, drift_still=0.0)
    cfg = Config(lambdas={"pose": 1e6, "detector": 1e-9}, pose=pose)  # the box measured every frame
    pipe = Pipeline(TruthDetector(scene), TruthPose(scene), cfg)
    gains = []
    for frame in scene.frames(2.0):
        rec = pipe.step(frame)
        if "pose" in rec.decisions and rec.decisions["pose"].per_target:
            gains.append(rec.decisions["pose"].gain)
    return gains


def test_a_box_growing_by_extent_makes_the_carried_pose_stale() -> None:
    """The carry rescales a pose with its box; when the box grew because more of the person came
    into view that is wrong, and the reshape term raises the gain of re-posing the person."""
    with_term, without = np.array(_entering_gains(1.0 / 3.0)), np.array(_entering_gains(0.0))
    assert len(with_term) == len(without) > 30
    assert np.all(with_term >= without - 1e-9)
    assert with_term[-1] > without[-1] + 5.0  # nats, once the box has grown by tens of pixels


def test_each_persons_run_is_priced_by_the_keypoints_it_produces() -> None:
    scene = _people_scene()
    # no cap on a run's crops: everyone is posed on the first frame; priced per keypoint when
    # the pose gain is in nats (valued in accuracy a run is priced per person: the test below)
    config = Config(pose=PoseRewardParams(max_run_frames=None, value="information"))
    pipe = Pipeline(TruthDetector(scene), TruthPose(scene), config)
    frames = list(scene.frames(1.0))
    rec = pipe.step(frames[0])
    assert rec.pose_targets  # everyone posed on the first frame
    policy = pipe.policy
    ref = policy._parts["pose"].kp_ref
    ids = pipe.tracker.ids[pipe.person_index()]
    assert ref == pytest.approx(max(pipe.memory.get(int(i)).conf_last.sum() for i in ids))
    memo = pipe.memory.get(int(ids[0]))
    half = memo.conf_last.copy()
    half[: len(half) // 2] = 0.0
    box = pipe.tracker.xyxy[pipe.person_index()][0]
    xy = memo.rel_xy * (box[2:] - box[:2]) + box[:2]
    pipe.memory.record(int(ids[0]), xy, half, box, frames[0].t, memo.sigma_last, memo.box_var_at_run)
    scale = policy._price_scale(pipe.memory.slots(ids.tolist()))
    assert scale[0] == pytest.approx(half.sum() / ref)
    rec = pipe.step(frames[1])
    per = rec.decisions["pose"].per_target
    price = pipe.lams["pose"] * pipe.pose.cost_ms * policy._price_scale(pipe.memory.slots(ids.tolist()))
    for row, tid in enumerate(ids.tolist()):
        assert per[tid]["reward"] == pytest.approx(per[tid]["gain"] - price[row])
    paper = Pipeline(TruthDetector(scene), TruthPose(scene), Config(variant="paper"))
    paper.step(frames[0])
    np.testing.assert_array_equal(
        paper.policy._price_scale(paper.memory.slots(ids.tolist())), np.ones(len(ids))
    )


def test_the_learned_drift_scales_the_detectors_track_gain() -> None:
    """``detection.learn_drift``: exact detections of still boxes (residuals far below what the
    motion model predicts) drive each track's drift scale down, and the detector's per-track gain
    with it; off (the default), the scale is learned but not used."""
    from heedful.config import DetectionRewardParams

    scene = SyntheticScene(actors=[Actor("cup", (100, 100), (60, 80), class_id=41, color=(200, 60, 60))])
    gains = {}
    for learn in (False, True):
        config = Config(detection=DetectionRewardParams(learn_drift=learn), lambdas={"detector": 0.01})
        pipe = Pipeline(TruthDetector(scene), None, config)
        records = [pipe.step(f) for f in scene.frames(2.0)]
        assert pipe.policy.drift.global_scale < 0.2  # learned either way
        gains[learn] = np.mean([r.decisions["detector"].terms["tracks"] for r in records[30:]])
    assert gains[True] < 0.5 * gains[False], gains


def test_a_config_flag_must_be_a_boolean() -> None:
    from heedful.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match="detection.learn_drift must be true or false"):
        config_from_dict({"detection": {"learn_drift": "yes"}})


def _two_people() -> SyntheticScene:
    return SyntheticScene(
        actors=[
            Actor("person", (80, 120), (80, 200), (0.0, 0.0), color=(200, 70, 70)),
            Actor("person", (300, 100), (80, 210), (60.0, 0.0), color=(70, 200, 70)),
        ]
    )


def _pose_gains(config: Config, seconds: float = 1.5) -> list[dict[int, float]]:
    scene = _two_people()
    pipe = Pipeline(TruthDetector(scene), TruthPose(scene), config)
    return [
        {tid: d["gain"] for tid, d in pipe.step(f).decisions["pose"].per_target.items()}
        for f in scene.frames(seconds)
    ]


def test_pose_valued_in_accuracy_grows_with_the_frames_held_and_the_motion() -> None:
    """The default pose value: person-frames of keypoint-AP credit a run restores, times the
    frames the pose would be held. Posed once on entry (then priced out, detector on every
    frame), the walker's value grows frame by frame and stays above the seated person's."""
    base = Config(
        lambdas={"detector": 0.0},
        worth={"pose": 1e9},
        pose=PoseRewardParams(max_age_s=None, max_run_frames=None),
    )
    gains = _pose_gains(base)
    still, walker = [g[1] for g in gains[1:]], [g[2] for g in gains[1:]]
    assert all(b >= a - 1e-12 for a, b in zip(walker, walker[1:]))  # held longer: worth more
    assert walker[-1] > 0 and all(w > s for w, s in zip(walker[3:], still[3:]))
    # the walker's held pose has lost its credit within a few frames (its value then grows with
    # the frames held alone); the seated person's decays slowly
    assert walker[7] > 3 * still[7]
    # counted as its share of the frame's keypoint AP (the default), each of two people's value
    # is half of what it is when every person-frame counts 1
    targets = _pose_gains(base.replace(credit_share="target"))
    for shared, whole in zip(gains[1:], targets[1:]):
        for tid in shared:
            assert shared[tid] == pytest.approx(0.5 * whole[tid], rel=1e-9, abs=1e-12)


def test_pose_valued_in_accuracy_is_priced_per_person_at_a_share_of_the_detectors_price_per_ms() -> None:
    scene = _two_people()
    pipe = Pipeline(TruthDetector(scene), TruthPose(scene), Config())
    frames = list(scene.frames(0.5))
    for f in frames:
        rec = pipe.step(f)
    # the detector's price per ms by default, or a share of it (Config.keypoint_price)
    assert pipe.lams["pose"] == pytest.approx(pipe.lams["detector"])
    third = Pipeline(TruthDetector(scene), TruthPose(scene), Config(keypoint_price=1.0 / 3.0))
    third.step(frames[0])
    assert third.lams["pose"] == pytest.approx(third.lams["detector"] / 3.0)
    ids = pipe.tracker.ids[pipe.person_index()].tolist()
    np.testing.assert_array_equal(pipe.policy._price_scale(pipe.memory.slots(ids)), np.ones(len(ids)))
    per = rec.decisions["pose"].per_target
    for tid in ids:
        assert per[tid]["reward"] == pytest.approx(per[tid]["gain"] - pipe.lams["pose"] * pipe.pose.cost_ms)
    # a worth of its own: person-frames per run of the pose model's nominal cost
    own = Pipeline(TruthDetector(scene), TruthPose(scene), Config(worth={"pose": 3.0}))
    own.step(frames[0])
    assert own.lams["pose"] == pytest.approx(3.0 / own.pose.cost.prior_ms)


def test_one_run_at_a_time_takes_newcomers_then_the_stalest_then_the_best_per_ms() -> None:
    """When a pose run holds fewer people than were chosen (docs/rewards.md, "One run at a
    time"): a person never posed goes first whatever the rewards say, then stale poses oldest
    first, then the rest by reward per ms."""
    from heedful.policy import HeedfulPolicy
    from heedful.scheduler import cap_targets

    age = np.array([0.2, 3.0, 1.5, 0.0, 0.4])
    reward = np.array([9.0, 0.1, 0.2, -1.0, 5.0])  # the newcomer's reward is the worst
    run_cost = np.full(5, 70.0)
    new = np.array([False, False, False, True, False])
    stale = np.array([False, True, True, False, False])
    priority = HeedfulPolicy._priority(age, reward, run_cost, new, stale)
    chosen = np.ones(5, bool)
    assert np.flatnonzero(cap_targets(chosen, priority, 1)).tolist() == [3]
    assert np.flatnonzero(cap_targets(chosen, priority, 3)).tolist() == [1, 2, 3]
    assert np.argsort(-priority, kind="stable").tolist() == [3, 1, 2, 0, 4]


def test_pose_learn_drift_scales_the_carry_by_what_the_runs_show() -> None:
    """``pose.learn_drift``: the truth pose carried with its box is exact (its keypoints sit at
    fixed places of the box), so the residuals of re-posing are far below what the drift
    constants expect and the whole-body pose's carry scale falls; off (the default), nothing is
    learned."""
    scene = _people_scene()
    frames = list(scene.frames(3.0))
    learned = Pipeline(
        TruthDetector(scene), TruthPose(scene), Config(pose=PoseRewardParams(learn_drift=True))
    )
    default = Pipeline(TruthDetector(scene), TruthPose(scene), Config())
    for frame in frames:
        learned.step(frame)
        default.step(frame)
    drift = learned.policy._parts["pose"].drift  # type: ignore[attr-defined]
    assert drift.runs > 0 and drift.scale_of("body") < 0.5
    assert default.policy._parts["pose"].drift.runs == 0  # type: ignore[attr-defined]


def _async_heedful(config: Config) -> list:
    """heedful on two people (one walking) in the asynchronous loop, at 30 FPS: a 20 ms detection
    lands on the next frame, a 30 ms pose crop too; the simulated frames."""
    scene = _two_people()
    frames = list(scene.frames(3.0))
    trace = record_trace(frames, TruthDetector(scene), TruthPose(scene), progress=False)
    det, pose = TraceDetector(trace, cost_ms=20.0), TracePose(trace, cost_ms=30.0)
    pipe = Pipeline(det, pose, config, policy=HeedfulPolicy())
    return StreamSimulator(pipe, det.run_ms, pose.run_ms, device="separate", charge_scheduler=False).run(
        frames
    )


def test_after_detection_a_pose_run_waits_a_frame_for_the_fresh_boxes() -> None:
    # pose.after_detection: on a frame the detector starts on (back before the next frame), no one
    # posed before is posed; they are posed on the next frame, from the boxes it corrects
    def co_started(sims: list) -> list[int]:
        posed: set[int] = set()
        out = []
        for f in sims:
            if "detector" in f.started and set(f.pose_started) & posed:
                out.append(f.index)
            posed |= set(f.pose_started)
        return out

    plain = _async_heedful(Config())
    waits = _async_heedful(Config(pose=PoseRewardParams(after_detection=True)))
    assert co_started(plain), "the scene never wants both at once: the test would prove nothing"
    assert co_started(waits) == []
    assert sum(len(f.pose_started) for f in waits) > 0
    # the runs it held back come one frame later, on the detector's fresh boxes
    after = [
        f.index
        for f in waits
        if f.pose_started and f.index - 1 in {g.index for g in waits if "detector" in g.started}
    ]
    assert after


def _gains_after_a_gesture(clock: str) -> dict[str, float]:
    """The pose gains, 0.8 s after both were posed, of a person who stood still and of one who
    moved for 0.3 s right after the run and has stood still since (both still on the frame
    valued), posed once on the first frame (the price is prohibitive afterwards), boxes detected
    on every frame."""

    def gesture(s: float) -> tuple[float, float]:
        return (200.0 * min(max(s - 0.1, 0.0), 0.3), 0.0)

    scene = SyntheticScene(
        actors=[
            Actor("person", (60, 120), (80, 200), color=(200, 70, 70)),
            Actor("person", (250, 100), (80, 200), color=(70, 200, 70), path=gesture),
        ]
    )
    pose = PoseRewardParams(max_age_s=None, max_run_frames=None, drift_clock=clock)
    pipe = Pipeline(
        TruthDetector(scene), TruthPose(scene), Config(lambdas={"pose": 1e6, "detector": 1e-9}, pose=pose)
    )
    for frame in scene.frames(0.8):
        rec = pipe.step(frame)
    per = rec.decisions["pose"].per_target
    by_x = sorted(per, key=lambda tid: float(pipe.tracker.xyxy[list(pipe.tracker.ids).index(tid), 0]))
    return {"still": per[by_x[0]]["gain"], "moved": per[by_x[1]]["gain"]}


def test_with_the_change_clock_a_pose_ages_with_the_movement_since_its_run() -> None:
    """``pose.drift_clock: change``: a person who moved after their run and stopped is worth
    re-posing more than one who never moved, although both are still now; on the time clock their
    drift is read from the motion status now, the same for both (policy.py: _drift_var)."""
    by_time, by_change = _gains_after_a_gesture("time"), _gains_after_a_gesture("change")
    assert by_change["still"] == pytest.approx(by_time["still"], rel=1e-6)  # no movement: no change
    assert by_change["moved"] > 2.0 * by_time["moved"]
    assert by_change["moved"] > 2.0 * by_change["still"]
