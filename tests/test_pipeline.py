"""The scheduling loop on synthetic scenes whose truth is known.

Every test drives :class:`heedful.pipeline.Pipeline` with :class:`TruthDetector` /
:class:`TruthPose` (fixed simulated costs: 20 ms per detector run, 40 ms per pose crop) over a
:class:`SyntheticScene` at 30 FPS, and checks what the loop decided, frame by frame.
"""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from heedful.bench.policies import AlwaysPolicy
from heedful.config import BudgetSpec, Config, DetectionRewardParams, PoseRewardParams
from heedful.pipeline import FrameRecord, Pipeline
from heedful.rewards.accuracy import metric_shares, track_loss
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.tracking import kalman
from heedful.tracking.kalman import KalmanParams
from heedful.tracking.tracker import TrackerParams
from heedful.types import Detections, Frame

FPS = 30.0
DET_MS = 20.0
POSE_MS = 40.0
VARIANTS = ("heedful", "paper")


def still_objects(n: int) -> list[Actor]:
    """Up to three still, non-person objects spread over a 640x480 frame."""
    objects = [
        Actor("cup", (100, 100), (60, 80), class_id=41, color=(200, 60, 60)),
        Actor("chair", (300, 260), (120, 150), class_id=56, color=(60, 200, 60)),
        Actor("box", (470, 60), (80, 80), class_id=1, color=(60, 60, 200)),
    ]
    return objects[:n]


def run(
    scene: SyntheticScene,
    config: Config | None = None,
    seconds: float = 10.0,
    pose: bool = False,
) -> tuple[Pipeline, list[FrameRecord]]:
    detector = TruthDetector(scene, prior_ms=DET_MS)
    pose_module = TruthPose(scene, prior_ms=POSE_MS) if pose else None
    pipeline = Pipeline(detector, pose_module, config or Config())
    records = [pipeline.step(frame) for frame in scene.frames(seconds)]
    return pipeline, records


def runs(records: list[FrameRecord], module: str = "detector") -> int:
    return sum(module in r.ran for r in records)


def track_ids(record: FrameRecord, class_name: str | None = None) -> set[int]:
    return {t["id"] for t in record.tracks if class_name is None or t["class"] == class_name}


# -- static scenes ----------------------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("objects", [2, 3])
def test_static_scene_detector_runs_rarely(variant: str, objects: int) -> None:
    scene = SyntheticScene(actors=still_objects(objects))
    _, records = run(scene, Config(variant=variant), seconds=20.0)
    assert len(records) == 600
    assert records[0].decisions["detector"].g1 and records[0].decisions["detector"].g1_reason == "first frame"
    # the scene never changes: no hard trigger after the first frame
    assert not any(r.decisions["detector"].g1 for r in records[1:])
    assert runs(records) < len(records) / 3
    # ... and the objects stay tracked, with the ids of the first frame
    assert all(track_ids(r) == set(range(1, objects + 1)) for r in records)


@pytest.mark.parametrize("variant", VARIANTS)
def test_static_scene_detector_runs_less_as_lambda_rises(variant: str) -> None:
    scene = SyntheticScene(actors=still_objects(2))
    counts = []
    for lam in (0.2, 0.4, 0.8):  # nats per ms; the default is worth 4 nats / 20 ms = 0.2
        _, records = run(scene, Config(variant=variant, lambdas={"detector": lam}), seconds=10.0)
        counts.append(runs(records))
    assert counts[0] > counts[1] > counts[2] >= 1, counts


def test_static_scene_detector_runs_less_as_worth_rises() -> None:
    scene = SyntheticScene(actors=still_objects(3))
    counts = []
    for worth in (4.0, 8.0, 16.0):
        _, records = run(scene, Config(worth={"detector": worth, "pose": 2.0}), seconds=10.0)
        counts.append(runs(records))
    assert counts[0] > counts[1] > counts[2] >= 1, counts


# -- objects entering ---------------------------------------------------------------------------


@pytest.mark.parametrize("worth", [4.0, 1000.0])
def test_object_appearing_fires_the_paper_hard_trigger(worth: float) -> None:
    """A big object (a third of the frame) appears at t = 5 s in a still scene: the paper's G1 on
    that frame.

    With a prohibitive worth the detector would otherwise never run again after the first frame,
    so the run on frame 150 is the trigger's."""
    big = Actor("box", (300, 40), (320, 300), t_in=5.0, class_id=1, color=(230, 230, 40))
    scene = SyntheticScene(actors=[*still_objects(2)[:1], big])
    _, records = run(scene, Config(variant="paper", worth={"detector": worth, "pose": 2.0}), seconds=6.0)
    k = int(5.0 * FPS)
    assert not records[k - 1].decisions["detector"].g1
    entered = records[k].decisions["detector"]
    assert entered.g1 and entered.g1_reason == "background change"
    assert entered.run and "detector" in records[k].ran
    assert records[k].scene["bg_changed"]
    assert len(track_ids(records[k])) == 2 and len(track_ids(records[k - 1])) == 1
    if worth > 100:
        assert runs(records[1:k]) == 0


def test_object_appearing_is_priced_by_heedfuls_discovery_term() -> None:
    """heedful prices a background change instead of forcing a run (docs/rewards.md, "Hard
    trigger G1"): at the default worth the big object's change makes the discovery term beat the
    price on the frame it appears; at a prohibitive worth it waits for the detector's age
    trigger, so it is tracked within ``detection.max_age_s``."""
    big = Actor("box", (300, 40), (320, 300), t_in=5.0, class_id=1, color=(230, 230, 40))
    scene = SyntheticScene(actors=[*still_objects(2)[:1], big])
    k = int(5.0 * FPS)
    _, records = run(scene, Config(), seconds=6.0)
    entered = records[k].decisions["detector"]
    assert records[k].scene["bg_changed"] and not entered.g1
    assert (
        entered.run and entered.terms["discovery"] > records[k - 1].decisions["detector"].terms["discovery"]
    )
    assert len(track_ids(records[k])) == 2
    _, records = run(scene, Config(worth={"detector": 1000.0, "pose": 2.0}), seconds=7.5)
    found = next(r.index for r in records if len(track_ids(r)) == 2)
    assert k <= found <= k + int(2.0 * FPS) + 1
    assert records[found].decisions["detector"].g1_reason == "detector stale"


@pytest.mark.parametrize(("variant", "worth"), [("paper", 1000.0), ("heedful", 4.0)])
def test_object_sliding_in_fast_is_detected_within_one_frame(variant: str, worth: float) -> None:
    """A big textured object sliding in from the left edge at 600 px/s changes the background
    (its checkerboard moves 20 px a frame): the paper's G1 fires within a frame of its appearing,
    even at a prohibitive price; heedful's discovery term beats the default price as fast."""
    slider = Actor(
        "box", (-300, 100), (300, 300), velocity=(600.0, 0.0), t_in=5.0, class_id=1, color=(230, 230, 40)
    )
    scene = SyntheticScene(actors=[*still_objects(1), slider])
    _, records = run(scene, Config(variant=variant, worth={"detector": worth, "pose": 2.0}), seconds=6.0)
    visible = next(r.index for r in records if len(scene.truth(r.t)) == 2)
    window = records[visible : visible + 2]
    if variant == "paper":
        assert any(r.decisions["detector"].g1 for r in window)
    assert any("detector" in r.ran for r in window)
    assert len(track_ids(records[visible + 1])) == 2


def test_object_sliding_in_slowly_is_found_by_the_discovery_term() -> None:
    """A slow slide-in changes too few pixels per frame for the hard trigger; heedful's discovery
    term re-checks an otherwise quiet scene, so the object is tracked within a few seconds."""
    slider = Actor(
        "box", (-150, 150), (150, 150), velocity=(30.0, 0.0), t_in=2.0, class_id=1, color=(230, 230, 40)
    )
    scene = SyntheticScene(actors=[slider])
    _, records = run(scene, Config(), seconds=8.0)
    visible = next(r.index for r in records if len(scene.truth(r.t)) == 1)
    found = next((r.index for r in records if len(r.tracks) == 1), None)
    assert found is not None, "the sliding object was never detected"
    assert (found - visible) / FPS < 3.0


# -- motion -------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_fast_object_makes_the_detector_run_more_than_a_slow_one(variant: str) -> None:
    counts = {}
    for speed in (5.0, 120.0):  # px/s; the object stays inside the frame for the whole run
        mover = Actor(
            "box", (100, 150), (80, 80), velocity=(speed, 0.3 * speed), class_id=1, color=(230, 230, 40)
        )
        _, records = run(SyntheticScene(actors=[mover]), Config(variant=variant), seconds=4.0)
        assert all(track_ids(r) == {1} for r in records)
        counts[speed] = runs(records)
    assert counts[120.0] > counts[5.0], counts


def test_heedfuls_detector_value_is_the_box_ap_credit_a_run_restores_over_its_horizon() -> None:
    """The detector's value in accuracy (docs/rewards.md, "Value in accuracy"): on a frame decided
    by hand, the tracks' term equals the held horizon times the credit one detection would
    restore, from the tracker's own prior; the horizon is the learned gap between starts (or the
    frames held, when longer)."""
    mover = Actor("box", (100, 150), (60, 60), velocity=(90.0, 30.0), class_id=1, color=(230, 230, 40))
    scene = SyntheticScene(actors=[mover])
    pipe = Pipeline(TruthDetector(scene, prior_ms=DET_MS), None, Config())
    frames = list(scene.frames(3.0))
    for frame in frames[:-1]:
        pipe.step(frame)
    policy = pipe.policy
    held = policy._held_frames + 1  # the frame about to be decided is held too
    gap = policy.detector_gap.frames
    assert gap is not None and gap >= 1.0  # the detector ran more than once: a gap was learned
    ctx = pipe.begin(frames[-1])
    tr = pipe.tracker
    _, hph, r = kalman.project_blocks(tr.mean, tr.prior_blocks, pipe.config.tracker.kalman)
    weight = pipe.relevance_of(tr.ids) * tr.score
    expected = max(held, gap) * track_loss(tr.mean[:, 2:4], hph, r, weight).sum()
    decision = policy.detector(ctx)
    assert expected > 0 and decision.terms["tracks"] == pytest.approx(expected)
    # the value is in box-AP credit: bounded by one object-frame per track and frame of horizon
    assert decision.terms["tracks"] <= max(held, gap) * len(tr)


def test_each_boxs_credit_counts_as_its_share_of_the_class_mean_box_ap() -> None:
    """``credit_share: metric`` (the default): COCO's box AP is a mean over classes of a mean
    over each class' boxes, so a mover alone in its class counts for half the frame's AP and
    each of two cups for a quarter; with ``credit_share: target`` every box counts 1."""
    actors = [
        Actor("box", (100, 150), (60, 60), velocity=(90.0, 30.0), class_id=1, color=(230, 230, 40)),
        Actor("cup", (400, 80), (50, 70), class_id=41, color=(200, 60, 60)),
        Actor("cup", (500, 300), (50, 70), class_id=41, color=(60, 60, 200)),
    ]
    scene = SyntheticScene(actors=actors)
    terms = {}
    for share in ("metric", "target"):
        pipe = Pipeline(TruthDetector(scene, prior_ms=DET_MS), None, Config(credit_share=share))
        frames = list(scene.frames(2.0))
        for frame in frames[:-1]:
            pipe.step(frame)
        policy = pipe.policy
        horizon = max(policy._held_frames + 1, policy.detector_gap.frames or 0.0)
        ctx = pipe.begin(frames[-1])
        tr = pipe.tracker
        assert len(tr) == 3
        _, hph, r = kalman.project_blocks(tr.mean, tr.prior_blocks, pipe.config.tracker.kalman)
        weight = pipe.relevance_of(tr.ids) * tr.score
        shares = metric_shares(tr.class_id) if share == "metric" else np.ones(3)
        expected = horizon * track_loss(tr.mean[:, 2:4], hph, r, weight * shares).sum()
        terms[share] = policy.detector(ctx).terms
        assert expected > 0 and terms[share]["tracks"] == pytest.approx(expected)
    np.testing.assert_allclose(metric_shares(np.array([1, 41, 41])), [0.5, 0.25, 0.25])
    # an unseen object would be one more of the frame's targets: 1 / (tracks + 1) of a frame
    assert terms["metric"]["discovery"] < terms["target"]["discovery"]


# -- pose -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("pose_mode", ["person", "frame"])
def test_person_entering_triggers_pose_on_first_tracked_frame(variant: str, pose_mode: str) -> None:
    person = Actor(
        "person", (380, 120), (90, 220), velocity=(-20.0, 0.0), t_in=2.0, class_id=0, color=(60, 200, 60)
    )
    scene = SyntheticScene(actors=[*still_objects(1), person])
    # no staleness trigger: this is about the gain-based decision
    config = Config(
        variant=variant,
        pose_mode=pose_mode,
        worth={"detector": 4.0, "pose": 1000.0},
        pose=PoseRewardParams(max_age_s=None),
    )
    _, records = run(scene, config, seconds=4.0, pose=True)
    first = next(r for r in records if track_ids(r, "person"))
    assert first.t >= 2.0
    (pid,) = track_ids(first, "person")
    dec = first.decisions["pose"]
    assert dec.g1 and dec.g1_reason == "person entered"
    assert "pose" in first.ran and pid in first.pose_targets
    if pose_mode == "person":
        assert dec.per_target[pid]["g1"] and dec.per_target[pid]["run"]
    # with a prohibitive worth the pose module never runs on that person again
    later = [r for r in records if r.index > first.index]
    assert later and not any(pid in r.pose_targets for r in later)


@pytest.mark.parametrize(("value", "bound"), [("information", 0.25), ("accuracy", 0.4)])
def test_still_person_is_skipped_while_moving_people_are_posed(value: str, bound: float) -> None:
    """Valued in nats (``pose.value: information``) a still person's gain grows with the log of
    its pose's age; in keypoint-AP credit (the default) its credit decays slowly but the frames
    it is held grow, so it is re-posed now and then: under 0.25 and 0.4 of the moving people's
    runs."""
    scene = SyntheticScene(
        actors=[
            Actor("person", (60, 120), (90, 220), class_id=0, color=(200, 60, 60)),
            Actor("person", (250, 100), (90, 220), velocity=(40.0, 0.0), class_id=0, color=(60, 200, 60)),
            Actor("person", (330, 150), (90, 220), velocity=(-25.0, 15.0), class_id=0, color=(60, 60, 200)),
        ]
    )
    # the gain's own discrimination, without the staleness trigger (tested below)
    config = Config(pose=PoseRewardParams(max_age_s=None, value=value))
    _, records = run(scene, config, seconds=6.0, pose=True)
    assert all(track_ids(r, "person") == {1, 2, 3} for r in records)
    posed = Counter(t for r in records for t in r.pose_targets)
    chosen = Counter(t for r in records for t, d in r.decisions["pose"].per_target.items() if d["run"])
    assert posed == chosen
    # the still person (id 1): posed on entry and refreshed now and then, far less than the others
    assert 1 <= posed[1] <= bound * min(posed[2], posed[3]), posed
    # on most frames where the pose module runs, it runs on moving people and skips the still one
    pose_frames = [r for r in records[1:] if r.pose_targets]
    skipped = sum(1 not in r.pose_targets for r in pose_frames)
    assert pose_frames and skipped >= 0.75 * len(pose_frames), (skipped, len(pose_frames))


def test_stale_pose_is_refreshed_at_max_age() -> None:
    """heedful's staleness trigger: with a prohibitive worth, a still person is re-posed once
    their pose is older than pose.max_age_s, and the record says why."""
    scene = SyntheticScene(actors=[Actor("person", (60, 120), (90, 220), class_id=0)])
    config = Config(worth={"detector": 4.0, "pose": 1000.0}, pose=PoseRewardParams(max_age_s=0.5))
    _, records = run(scene, config, seconds=3.0, pose=True)
    times = [r.t for r in records if r.pose_targets]
    assert len(times) >= 5
    gaps = np.diff(times)
    assert np.all(gaps > 0.5) and np.all(gaps < 0.5 + 2.5 / FPS)
    refreshed = [r for r in records[1:] if r.pose_targets]
    assert all(r.decisions["pose"].g1_reason == "pose stale" for r in refreshed)
    # the paper variant has no such trigger: never "pose stale", on any frame
    _, paper = run(scene, config.replace(variant="paper"), seconds=3.0, pose=True)
    assert all(r.decisions["pose"].g1_reason != "pose stale" for r in paper)


def test_estimated_poses_follow_the_box_between_runs() -> None:
    person = Actor("person", (100, 120), (90, 220), velocity=(60.0, 10.0), class_id=0, color=(60, 200, 60))
    scene = SyntheticScene(actors=[person])
    # pose only on entry, then carried (no staleness trigger)
    config = Config(worth={"detector": 4.0, "pose": 1000.0}, pose=PoseRewardParams(max_age_s=None))
    _, records = run(scene, config, seconds=3.0, pose=True)
    assert records[0].pose_targets == [1] and not records[0].poses.estimated[0]
    ran_at = records[0].to_dict()
    box0 = np.array(ran_at["tracks"][0]["xyxy"])
    rel0 = (np.array(ran_at["poses"][0]["keypoints"])[:, :2] - box0[:2]) / (box0[2:] - box0[:2])
    skipped = [r for r in records[1:] if "pose" not in r.ran]
    assert len(skipped) == len(records) - 1
    for r in skipped:
        out = r.to_dict()
        (p,) = out["poses"]
        assert p["track_id"] == 1 and p["measured"] is False and p["age_ms"] > 0
        box = np.array(out["tracks"][0]["xyxy"])
        kp = np.array(p["keypoints"])[:, :2]
        np.testing.assert_allclose((kp - box[:2]) / (box[2:] - box[:2]), rel0, atol=0.02)
    # the box (and with it the carried pose) really moved, following the person
    last = skipped[-1].to_dict()
    moved = np.array(last["poses"][0]["keypoints"])[:, :2].mean(0) - np.array(
        ran_at["poses"][0]["keypoints"]
    )[:, :2].mean(0)
    assert moved[0] > 0.5 * 60.0 * skipped[-1].t
    truth = scene.truth(skipped[-1].t).xyxy[0]
    assert np.abs(np.array(last["tracks"][0]["xyxy"]) - truth).max() < 10.0


# -- track lifecycle ------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_skipped_frames_never_delete_tracks(variant: str) -> None:
    slow = Actor("ball", (200, 200), (70, 70), velocity=(4.0, 2.0), class_id=32, color=(230, 230, 40))
    scene = SyntheticScene(actors=[*still_objects(3), slow])
    # 20,000 nats per run: never worth it; no age trigger (this is about the tracks' lifecycle)
    config = Config(
        variant=variant, lambdas={"detector": 1e3}, detection=DetectionRewardParams(max_age_s=None)
    )
    pipeline, records = run(scene, config, seconds=12.0)
    assert runs(records) <= 3  # the first frame (G1) and at most a couple of triggers
    assert records[0].ran == ["detector"]
    assert all(track_ids(r) == {1, 2, 3, 4} for r in records)
    assert pipeline.detector.calls == runs(records)  # type: ignore[attr-defined]
    # unobserved tracks grow uncertain but live on
    entropy = [next(t["entropy"] for t in r.tracks if t["id"] == 4) for r in records[-300:]]
    assert entropy[-1] > entropy[0]
    assert not any(t["measured"] for r in records[1:] if "detector" not in r.ran for t in r.tracks)


# -- budgets --------------------------------------------------------------------------------------


def budget_scene() -> SyntheticScene:
    return SyntheticScene(
        actors=[
            Actor("cup", (60, 120), (90, 120), class_id=41, color=(200, 60, 60)),
            Actor("person", (250, 100), (90, 220), velocity=(40.0, 0.0), class_id=0, color=(60, 200, 60)),
            Actor("box", (400, 300), (100, 100), velocity=(-20.0, -10.0), class_id=1, color=(60, 60, 200)),
        ]
    )


def detector_ms_per_s(records: list[FrameRecord]) -> float:
    """Simulated detector compute per second of video: runs times the fixed cost."""
    return runs(records) * DET_MS / (len(records) / FPS)


@pytest.mark.parametrize(
    ("spec", "target"),
    [
        (BudgetSpec(ms_per_s=100.0), 100.0),
        (BudgetSpec(ms_per_s=200.0), 200.0),
        (BudgetSpec(share=0.25), 0.25 * DET_MS * FPS),
        (BudgetSpec(share=0.5), 0.5 * DET_MS * FPS),
    ],
    ids=["100ms_per_s", "200ms_per_s", "share25", "share50"],
)
def test_detector_budget_converges(spec: BudgetSpec, target: float) -> None:
    _, records = run(budget_scene(), Config(budget={"detector": spec}), seconds=9.0)
    rate = detector_ms_per_s(records[int(5 * FPS) :])  # the last 4 s, after 5 s of video
    assert abs(rate - target) <= 0.15 * target, (rate, target)
    lams = [r.decisions["detector"].lam for r in records]
    assert lams[-1] != lams[0]  # lambda was adjusted, not the fixed one


def device_ms_per_s(records: list[FrameRecord]) -> float:
    """Simulated compute of every module per second of video: detector runs and pose crops."""
    crops = sum(len(r.pose_targets) for r in records)
    return (runs(records) * DET_MS + crops * POSE_MS) / (len(records) / FPS)


@pytest.mark.parametrize("share", [0.15, 0.25])
def test_device_budget_meets_its_share_of_the_device(share: float) -> None:
    """One price on device time (docs/budget.md): all modules together meet the device share, once
    settled, within 5 % (the scheduler issue's target); the common multiplier moved."""
    scene = budget_scene()
    _, free = run(scene, Config(), seconds=12.0, pose=True)
    _, records = run(scene, Config(budget={"device": BudgetSpec(share=share)}), seconds=12.0, pose=True)
    target = share * 1000.0
    assert device_ms_per_s(free) > 1.2 * target  # the budget binds: unbudgeted, heedful spends more
    rate = device_ms_per_s(records[int(3 * FPS) :])  # settled: after the first 3 s
    assert abs(rate - target) <= 0.05 * target, (rate, target)
    assert runs(records) > 0 and runs(records, "pose") > 0  # both modules keep running
    lams = [r.decisions["detector"].lam for r in records]
    assert max(lams) > 1.5 * lams[0]  # the common price rose above the base


@pytest.mark.parametrize("share", [0.1, 0.25])
def test_a_device_budget_the_scene_cannot_spend_is_spent_by_age(share: float) -> None:
    """An empty scene offers the detector almost nothing (the discovery prior, and the arrivals
    its runs never find teach it less): unbudgeted it runs every max age. Under a device budget
    spent in full (``spend="all"``) its value is at least the base price times its age over its maximum age, so the controller,
    lowering the price of device time, spends the budget by age: within 5 % once settled."""
    scene = SyntheticScene(actors=[])
    _, free = run(scene, Config(), seconds=10.0, pose=True)
    spent = Config(budget={"device": BudgetSpec(share=share, spend="all")})
    _, records = run(scene, spent, seconds=10.0, pose=True)
    target = share * 1000.0
    assert device_ms_per_s(free) < 0.5 * target  # the scene's value alone spends less than half
    rate = device_ms_per_s(records[int(3 * FPS) :])
    assert abs(rate - target) <= 0.05 * target, (rate, target)
    assert any(r.decisions["detector"].terms.get("age", 0.0) > 0 for r in records)


def test_a_budget_spent_up_to_is_a_ceiling_the_empty_scene_leaves_unspent() -> None:
    """``BudgetSpec.spend="up-to"`` (docs/budget.md "Up to the budget"): the price of device time
    never falls below the base one, so an empty scene, which spends the budget by age under
    ``"all"``, spends what it would without a budget; a scene that needs more is held to it."""
    empty = SyntheticScene(actors=[])
    _, free = run(empty, Config(), seconds=6.0, pose=True)
    up_to = Config(budget={"device": BudgetSpec(share=0.25, spend="up-to")})
    _, records = run(empty, up_to, seconds=6.0, pose=True)
    assert all(r.decisions["detector"].lam >= free[0].decisions["detector"].lam for r in records)
    assert device_ms_per_s(records) <= 1.2 * device_ms_per_s(free) < 0.5 * 250.0
    _, busy = run(
        budget_scene(),
        Config(budget={"device": BudgetSpec(share=0.15, spend="up-to")}),
        seconds=12.0,
        pose=True,
    )
    assert abs(device_ms_per_s(busy[int(3 * FPS) :]) - 150.0) <= 0.05 * 150.0


def test_a_device_budget_above_what_the_scene_can_use_holds_its_price() -> None:
    """Anti-windup (docs/budget.md): with a budget spent in full above the detector's every-frame
    compute, the empty room's under-spend lowers the price only until the detector runs on every frame; a rate
    window later nothing more could be bought and the price holds, instead of winding down toward zero
    (the price a person walking in then meets: it had fallen 300-fold on one-by-one-person)."""
    scene = SyntheticScene(actors=[Actor("person", (60, 120), (90, 220), velocity=(30.0, 0.0), t_in=4.0)])
    spent = Config(budget={"device": BudgetSpec(share=0.75, spend="all")})
    _, records = run(scene, spent, seconds=6.0, pose=True)
    empty = [r for r in records if r.t < 4.0]
    every = [i for i in range(len(empty)) if all("detector" in r.ran for r in empty[i:])]
    assert every and empty[every[0]].t < 2.5  # the detector ran on every frame from then on
    held = {r.decisions["detector"].lam for r in empty[every[0] + int(FPS) + 1 :]}  # a window later
    assert len(held) == 1, sorted(held)
    entered = [r for r in records if r.t >= 4.0]
    assert any(r.pose_targets for r in entered[:3])  # the person is posed as they walk in


def test_under_a_dear_device_a_stale_detector_waits_until_it_is_that_overdue() -> None:
    """Under a device budget the detector's age trigger is priced: its value floor is the base
    price times age / max_age, so with device time five times dearer (the price pinned at 5) it
    re-runs once it is five max ages old, counted from its start on the first frame at t = 0."""
    from heedful.scheduler import BudgetController

    config = Config(
        worth={"detector": 1e6, "pose": 2.0},  # only the age floor can make it worth running
        detection=DetectionRewardParams(max_age_s=0.5),
        budget={"device": BudgetSpec(share=0.5)},
    )
    pipe = Pipeline(TruthDetector(budget_scene(), prior_ms=DET_MS), None, config)
    frames = list(budget_scene().frames(5.0))
    records = [pipe.step(frames[0])]
    pipe.policy.device_budget = BudgetController(500.0, lam=5.0, lam_min=5.0, lam_max=5.0)
    records += [pipe.step(f) for f in frames[1:]]
    times = [r.t for r in records if "detector" in r.ran]
    assert times[0] == 0.0 and len(times) >= 2, times
    assert 2.5 <= times[1] <= 2.5 + 2.0 / FPS, times


def test_a_fixed_device_price_defers_every_age_trigger_by_that_price() -> None:
    """``Config.device_price``: a fixed price on device time (no budget) prices the age triggers
    as a budget does, so at device time three times dearer a still scene's detector re-runs once
    it is three maximum ages old and a still person's pose once it is three maximum ages old;
    at the default price of 1 the same configuration keeps the hard triggers at one maximum age."""
    scene = SyntheticScene(actors=[Actor("person", (60, 120), (90, 220), class_id=0)])
    base = Config(
        worth={"detector": 1e6, "pose": 1e6},  # only the age triggers make a run worth it
        detection=DetectionRewardParams(max_age_s=0.5),
        pose=PoseRewardParams(max_age_s=0.5),
    )
    for price, reasons in ((1.0, {"detector stale", "pose stale"}), (3.0, {""})):
        _, records = run(scene, base.replace(device_price=price), seconds=5.0, pose=True)
        for module in ("detector", "pose"):
            times = [r.t for r in records if module in r.ran]
            gaps = np.diff(times)
            limit = price * 0.5
            assert len(times) >= 3 and np.all(gaps >= limit - 1e-9), (module, times)
            assert np.all(gaps < limit + 2.5 / FPS), (module, times)
            assert {r.decisions[module].g1_reason for r in records[1:] if module in r.ran} <= reasons
    # a person entering is still posed at once (unlike under a budget, where that is priced too)
    walker = _walker_enters(1.0)
    _, records = run(walker, base.replace(device_price=3.0), seconds=3.0, pose=True)
    seen = next(r.t for r in records if track_ids(r, "person"))
    posed = next(r for r in records if "pose" in r.ran)
    assert posed.t == seen and posed.decisions["pose"].g1_reason == "person entered"
    with pytest.raises(ValueError, match="device_price"):
        Config(device_price=0.0)
    with pytest.raises(ValueError, match="a device budget sets the price"):
        Config(device_price=2.0, budget={"device": BudgetSpec(share=0.5)})


def _pinned(price: float, config: Config, scene: SyntheticScene, seconds: float) -> list[FrameRecord]:
    """``scene`` through heedful under ``config``, device time priced at ``price`` from frame 1."""
    from heedful.scheduler import BudgetController

    pipe = Pipeline(TruthDetector(scene, prior_ms=DET_MS), TruthPose(scene, prior_ms=POSE_MS), config)
    frames = list(scene.frames(seconds))
    records = [pipe.step(frames[0])]
    pipe.policy.device_budget = BudgetController(500.0, lam=price, lam_min=price, lam_max=price)
    return records + [pipe.step(f) for f in frames[1:]]


def _walker_enters(at: float) -> SyntheticScene:
    return SyntheticScene(
        actors=[Actor("person", (250, 100), (90, 220), t_in=at, class_id=0, color=(60, 200, 60))]
    )


def test_under_a_device_budget_a_person_entering_is_priced_not_forced() -> None:
    """Unbudgeted, a person the detector finds is posed at once ("person entered", forced). Under a
    device budget that trigger is priced as a stale pose is: a new person is as due as a pose one
    maximum age old, more so with each second waited, so at device time three times dearer (and a
    pose whose own value is negligible) the run waits until the person has waited two maximum ages."""
    scene = _walker_enters(1.0)
    config = Config(worth={"detector": 0.5, "pose": 1e6}, budget={"device": BudgetSpec(share=0.5)})
    free = run(scene, Config(worth={"detector": 0.5, "pose": 1e6}), seconds=5.0, pose=True)[1]
    assert any(r.decisions["pose"].g1_reason == "person entered" for r in free)
    records = _pinned(3.0, config, scene, 5.0)
    assert not any(r.decisions["pose"].g1 for r in records)
    seen = next(r.t for r in records if track_ids(r, "person"))
    posed = next(r.t for r in records if "pose" in r.ran)
    limit = config.pose.max_age_s
    assert 2 * limit <= posed - seen <= 2 * limit + 2.0 / FPS, (seen, posed)


def test_max_overdue_floors_every_module_whatever_the_price() -> None:
    """``Config.max_overdue``: at a prohibitive price of device time, the detector still re-runs
    once ``max_overdue`` maximum ages have passed since its start, and the pose module once it has
    not run for as long (on one person); without it neither re-runs."""
    scene = budget_scene()
    base = Config(budget={"device": BudgetSpec(share=0.5)})
    dear = _pinned(1e4, base, scene, 8.0)
    assert sum("detector" in r.ran for r in dear[1:]) == 0 and sum("pose" in r.ran for r in dear[5:]) <= 1
    records = _pinned(1e4, base.replace(max_overdue=1.5), scene, 8.0)
    det = [r.t for r in records if "detector" in r.ran]
    pose = [r.t for r in records if "pose" in r.ran]
    det_limit = 1.5 * base.detection.max_age_s
    pose_limit = 1.5 * base.pose.max_age_s
    assert len(det) >= 3 and np.all(np.diff(det) <= det_limit + 2.0 / FPS), det
    assert len(pose) >= 4 and np.all(np.diff(pose[1:]) <= pose_limit + 2.0 / FPS), pose
    assert all(len(r.pose_targets) <= 1 for r in records if "pose" in r.ran and r.t > 1.0)
    with pytest.raises(ValueError, match="max_overdue"):
        Config(max_overdue=0.5)


def test_device_budget_is_checked() -> None:
    with pytest.raises(ValueError, match="Config.budget.gpu: no such budget"):
        Config(budget={"gpu": BudgetSpec(share=0.5)})


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_detector_never_sleeps_past_its_max_age(variant: str) -> None:
    """heedful's detector age trigger: at a prohibitive price a still scene is re-detected every
    ``detection.max_age_s`` (the paper variant has no such trigger)."""
    config = Config(
        variant=variant, worth={"detector": 1e9, "pose": 2.0}, detection=DetectionRewardParams(max_age_s=0.5)
    )
    _, records = run(SyntheticScene(actors=still_objects(2)), config, seconds=4.0)
    times = [r.t for r in records if "detector" in r.ran]
    if variant == "paper":
        assert len(times) <= 2, times  # the first frame (and a background change at most)
        return
    gaps = np.diff(times)
    assert len(times) >= 7 and np.all(gaps > 0.5) and np.all(gaps < 0.5 + 1.5 / FPS), gaps
    assert all(
        r.decisions["detector"].g1_reason == "detector stale" for r in records[1:] if "detector" in r.ran
    )


def test_a_pose_run_holds_one_frame_of_crops_and_everyone_is_posed() -> None:
    """heedful's pose run holds the crops that fit in ``pose.max_run_frames`` frame periods (at
    30 FPS and 40 ms a crop: one); five people entering at once are posed one per run, each within
    five runs, never-posed people first (docs/rewards.md, "One run at a time")."""
    people = [
        Actor(
            "person",
            (20 + 120 * i, 100),
            (80, 200),
            velocity=(10.0 * i, 0.0),
            class_id=0,
            color=(40 * i, 200, 60),
        )
        for i in range(5)
    ]
    scene = SyntheticScene(actors=people)
    _, records = run(scene, Config(), seconds=3.0, pose=True)
    assert all(len(r.pose_targets) <= 1 for r in records)
    first = {}
    for r in records:
        for tid in r.pose_targets:
            first.setdefault(tid, r.index)
    assert len(first) == 5 and max(first.values()) <= 6, first
    # uncapped, the first run holds everyone
    _, uncapped = run(scene, Config(pose=PoseRewardParams(max_run_frames=None)), seconds=0.2, pose=True)
    assert len(uncapped[0].pose_targets) == 5


# -- records --------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("pose_mode", ["person", "frame"])
def test_both_variants_run_end_to_end_and_records_are_json(variant: str, pose_mode: str) -> None:
    scene = SyntheticScene(
        actors=[
            *still_objects(2),
            Actor("person", (250, 100), (90, 220), velocity=(40.0, 0.0), class_id=0, color=(60, 200, 60)),
            Actor(
                "person",
                (500, 200),
                (80, 200),
                velocity=(-30.0, 0.0),
                t_in=0.5,
                class_id=0,
                color=(200, 200, 200),
            ),
        ]
    )
    _, records = run(scene, Config(variant=variant, pose_mode=pose_mode), seconds=2.0, pose=True)
    assert runs(records) >= 1 and runs(records, "pose") >= 1
    for r in records:
        out = json.loads(json.dumps(r.to_dict()))
        assert {"index", "t", "ran", "decisions", "tracks", "poses"} <= set(out)
        assert out["index"] == r.index and out["t"] == pytest.approx(r.t)
        assert set(out["decisions"]) == {"detector", "pose"}
        for d in out["decisions"].values():
            assert {"g1", "gain", "cost_ms", "lambda", "reward", "run"} <= set(d)
            assert isinstance(d["g1"], bool) and isinstance(d["run"], bool)
        assert set(out["ran"]) == {m for m, d in out["decisions"].items() if d["run"]}
        for t in out["tracks"]:
            assert {"id", "xyxy", "class", "score", "relevance", "measured", "entropy"} <= set(t)
            assert len(t["xyxy"]) == 4
        persons = {t["id"] for t in out["tracks"] if t["class"] == "person"}
        for p in out["poses"]:
            assert {"track_id", "layout", "keypoints", "measured", "age_ms"} <= set(p)
            assert p["track_id"] in persons and p["layout"] == "coco17"
            assert np.array(p["keypoints"]).shape == (17, 3)
            # run on this frame and fused before it closed (Pipeline.step): measured, age 0
            assert p["measured"] == (p["track_id"] in r.pose_targets)
            assert (p["age_ms"] == 0) == p["measured"]
    assert len(track_ids(records[-1], "person")) == 2


# -- time -----------------------------------------------------------------------------------------


def test_repeated_and_backward_timestamps_are_repaired() -> None:
    scene = SyntheticScene(
        actors=[*still_objects(2), Actor("person", (250, 100), (90, 220), velocity=(40.0, 0.0))]
    )
    pipeline = Pipeline(TruthDetector(scene), TruthPose(scene), Config())
    raw = [k / 30 for k in (0, 1, 2, 2, 4, 5, 3, 7, 8, 8, 10, 0, 12)]
    records = [pipeline.step(Frame(i, t, scene.render(max(t, 0.0)))) for i, t in enumerate(raw)]
    times = np.array([r.t for r in records])
    assert np.all(np.diff(times) > 0)
    reasons = [rep["reason"] for rep in pipeline.timebase.repairs]
    assert reasons == ["repeated", "backward", "repeated", "backward"]
    assert [rep["index"] for rep in pipeline.timebase.repairs] == [3, 6, 9, 11]
    assert all(len(r.tracks) == 3 for r in records)


def test_a_pose_with_no_confident_keypoint_is_not_written() -> None:
    """An empty pose (a run that found nobody, carried) is nobody's: the record leaves it out
    (350 of 531 poses on a kitchen clip were such), and keeps the others."""
    from heedful.layouts import COCO17
    from heedful.pipeline import FrameRecord
    from heedful.types import KEYPOINT_MIN_CONF, Poses

    conf = np.zeros((3, 17))
    conf[0] = 0.9
    conf[1] = KEYPOINT_MIN_CONF  # at the threshold: not seen
    conf[2, 5] = KEYPOINT_MIN_CONF + 0.01  # one keypoint seen is enough
    poses = Poses(np.zeros((3, 17, 2)), conf, COCO17, track_id=np.array([4, 5, 6]))
    record = FrameRecord(index=0, t=0.0, ran=[], decisions={}, tracks=[], poses=poses, scheduler_ms=0.0)
    assert [p["track_id"] for p in record.to_dict()["poses"]] == [4, 6]


def test_track_records_carry_velocity_age_and_hits() -> None:
    """A walker at a known velocity: the record's velocity converges to it, ``track_age_s`` counts
    from its first detection and ``hits`` counts the detector runs that matched it."""
    walker = Actor("person", (40, 100), (60, 150), velocity=(60.0, -15.0), t_in=0.5)
    scene = SyntheticScene(actors=[walker])
    pipeline = Pipeline(TruthDetector(scene, prior_ms=DET_MS), None, policy=AlwaysPolicy())
    records = [pipeline.step(frame) for frame in scene.frames(3.0)]
    born = next(r for r in records if r.tracks)
    assert born.t == pytest.approx(0.5, abs=1 / FPS) and born.tracks[0]["hits"] == 1
    assert born.tracks[0]["track_age_s"] == 0.0
    last = records[-1].tracks[0]
    assert last["id"] == born.tracks[0]["id"]
    assert last["track_age_s"] == pytest.approx(records[-1].t - born.t, abs=1e-3)
    matched = sum(1 for r in records if r.tracks and r.tracks[0]["measured"])
    assert last["hits"] == matched
    np.testing.assert_allclose(last["velocity"], [60.0, -15.0], atol=3.0)


class _OffsetFirstDetector(TruthDetector):
    """The true boxes, shifted right by ``dx`` px on the first frame only: a detector error that a
    later run corrects."""

    def __init__(self, scene: SyntheticScene, dx: float) -> None:
        super().__init__(scene, prior_ms=DET_MS)
        self.dx = dx

    def _detect(self, image: np.ndarray) -> Detections:
        truth = self.scene.truth(self._t)
        if self.calls > 1:
            return truth
        return Detections(
            truth.xyxy + [self.dx, 0, self.dx, 0], truth.score, truth.class_id, truth.class_name
        )


@pytest.mark.parametrize("reanchor", [True, False])
def test_a_box_correction_after_a_pose_run_leaves_the_pose_on_the_person(reanchor: bool) -> None:
    # a person who stands still, with a filter that expects it (a new track's velocity is not a
    # guess of a walker's): a correction of the box then is the first detection's error
    person = Actor("person", (200, 120), (90, 220), class_id=0, color=(60, 200, 60))
    scene = SyntheticScene(actors=[person])
    config = Config(  # pose on entry only; the detector re-runs by age
        worth={"detector": 1000.0, "pose": 1000.0},
        detection=DetectionRewardParams(max_age_s=0.2),
        pose=PoseRewardParams(max_age_s=None, reanchor=reanchor),
        tracker=TrackerParams(kalman=KalmanParams(std_weight_velocity=1e-4)),
    )
    pose = TruthPose(scene, prior_ms=POSE_MS)
    pipeline = Pipeline(_OffsetFirstDetector(scene, dx=30.0), pose, config)
    records = [pipeline.step(frame) for frame in scene.frames(1.0)]
    assert records[0].pose_targets == [1] and pose.crops == 1  # posed once, on the offset box
    assert runs(records) >= 3  # ... and the box corrected by the later runs
    truth_box = scene.truth(0.0).xyxy[0]
    truth_xy = truth_box[:2] + pose._rel * (truth_box[2:] - truth_box[:2])
    last = records[-1].to_dict()
    assert np.abs(np.array(last["tracks"][0]["xyxy"]) - truth_box).max() < 5.0  # the box is right
    err = np.abs(np.array(last["poses"][0]["keypoints"])[:, :2] - truth_xy)[:, 0].mean()
    if reanchor:  # measured on the person: the box's error is not theirs
        assert err < 5.0
    else:  # carried with the box (the paper's estimate), they moved by its correction
        assert err > 20.0


def test_a_carried_poses_score_falls_with_the_carry_and_a_fresh_ones_is_its_confidence() -> None:
    """types.Poses.score: on the frame its run lands a pose scores its mean keypoint confidence;
    carried after, with its walking person's box, it scores less on every frame, and the record
    writes it (stages/pose.py: _carried_trust)."""
    scene = SyntheticScene(actors=[Actor("person", (60, 120), (80, 200), (60.0, 0.0))])
    cfg = Config(lambdas={"pose": 1e6, "detector": 1e-9}, pose=PoseRewardParams(max_age_s=None))
    pipe = Pipeline(TruthDetector(scene), TruthPose(scene), cfg)
    scores, measured = [], []
    for frame in scene.frames(1.0):
        rec = pipe.step(frame)
        if rec.poses is not None and len(rec.poses):
            scores.append(float(rec.poses.score[0]))
            measured.append(bool(rec.poses.measured[0]))
            line = rec.to_dict()["poses"][0]
            assert line["score"] == pytest.approx(scores[-1], abs=1e-4)
            if measured[-1]:
                assert scores[-1] == pytest.approx(float(rec.poses.confidence[0].mean()))
    assert measured[0] and not any(measured[1:]) and len(scores) > 20
    assert np.all(np.diff(scores) <= 1e-12) and scores[-1] < 0.8 * scores[0]
