"""MediaPipe's detect-when-lost rule (heedful.bench.policies.DetectWhenLostPolicy) on synthetic scenes,
through the real loop: N expected targets, presence threshold T, and its names."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.bench.policies import DetectWhenLostPolicy, make_policy
from heedful.bench.run import SWEEPS
from heedful.pipeline import FrameRecord, Pipeline
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose

FPS = 30.0
SECONDS = 1.0  # 30 frames
STILL = Actor("person", (40, 40), (40, 90), velocity=(5.0, 0.0))
LATE = Actor("person", (200, 60), (36, 80), t_in=0.5)  # enters on frame 15


class FaintPose(TruthPose):
    """TruthPose with every keypoint's confidence set to ``conf`` (the presence of its poses)."""

    def __init__(self, scene: SyntheticScene, conf: float) -> None:
        super().__init__(scene)
        self.conf = conf

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy, conf = super()._estimate_one(image, box)
        return xy, np.full_like(conf, self.conf)


def _run(
    actors: list[Actor], policy: DetectWhenLostPolicy, pose_conf: float | None = 0.9
) -> list[FrameRecord]:
    scene = SyntheticScene(width=320, height=240, fps=FPS, actors=actors)
    pose = None if pose_conf is None else FaintPose(scene, pose_conf)
    pipe = Pipeline(TruthDetector(scene), pose, policy=policy)
    return [pipe.step(f) for f in scene.frames(SECONDS)]


def _detector_frames(records: list[FrameRecord]) -> list[int]:
    return [r.index for r in records if "detector" in r.ran]


def _reasons(records: list[FrameRecord]) -> list[str]:
    return [r.decisions["detector"].g1_reason for r in records]


def _people(record: FrameRecord) -> int:
    return sum(t["class"] == "person" for t in record.tracks)


def test_one_tracked_person_of_high_presence_is_detected_once() -> None:
    records = _run([STILL], DetectWhenLostPolicy(0.5, 1))
    assert _detector_frames(records) == [0]
    assert _reasons(records) == ["first frame"] + [""] * (len(records) - 1)
    assert [_people(r) for r in records] == [1] * len(records)
    # the pose module runs whenever it is free, on the tracked person (synchronous loop: every frame)
    assert all("pose" in r.ran for r in records) and all(r.pose_targets == [1] for r in records)


def test_nothing_tracked_re_detects_every_frame_until_someone_is_found() -> None:
    records = _run([LATE], DetectWhenLostPolicy(0.5, 1))
    assert _detector_frames(records) == list(range(16))  # 0..14 find nobody, 15 finds the person
    assert _reasons(records)[1:16] == ["nothing tracked"] * 15
    assert _people(records[15]) == 1 and "pose" not in records[14].ran


def test_a_second_person_is_found_with_two_targets_only() -> None:
    one = _run([STILL, LATE], DetectWhenLostPolicy(0.5, 1))
    assert _detector_frames(one) == [0]
    assert _people(one[-1]) == 1  # the newcomer is never detected with N = 1
    two = _run([STILL, LATE], DetectWhenLostPolicy(0.5, 2))
    # fewer than 2 tracked: the detector re-runs every frame until the second person is tracked
    assert _detector_frames(two) == list(range(16))
    assert _reasons(two)[1:16] == ["fewer tracked than expected"] * 15
    assert [_people(r) for r in two] == [1] * 15 + [2] * 15
    assert two[-1].pose_targets == [1, 2]
    # with both present from the start, N = 2 is satisfied on the first detection
    early = Actor("person", (200, 60), (36, 80))
    assert _detector_frames(_run([STILL, early], DetectWhenLostPolicy(0.5, 2))) == [0]


def test_low_presence_re_detects_at_its_threshold() -> None:
    faint = _run([STILL], DetectWhenLostPolicy(0.5, 1), pose_conf=0.3)
    assert _detector_frames(faint) == list(range(len(faint)))
    assert _reasons(faint)[1:] == ["low presence"] * (len(faint) - 1)
    assert _detector_frames(_run([STILL], DetectWhenLostPolicy(0.1, 1), pose_conf=0.3)) == [0]
    # the presence is the latest pose's: T = 0.95 re-detects on high-presence poses too
    assert _detector_frames(_run([STILL], DetectWhenLostPolicy(0.95, 1))) == list(range(30))


def test_without_a_pose_module_presence_never_triggers() -> None:
    records = _run([STILL], DetectWhenLostPolicy(0.99, 1), pose_conf=None)
    assert _detector_frames(records) == [0]


# -- names ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "n", "t", "canonical"),
    [
        ("detect-when-lost", 1, 0.5, "detect-when-lost"),
        ("detect-when-lost-n4-t0.7", 4, 0.7, "detect-when-lost-n4-t0.7"),
        ("detect-when-lost-t0.7-n4", 4, 0.7, "detect-when-lost-n4-t0.7"),
        ("detect-when-lost-n2", 2, 0.5, "detect-when-lost-n2"),
        ("detect-when-lost-t0.3", 1, 0.3, "detect-when-lost-t0.3"),
        ("detect-when-lost-n1-t0.5", 1, 0.5, "detect-when-lost"),
    ],
)
def test_names(name: str, n: int, t: float, canonical: str) -> None:
    policy = make_policy(name)
    assert isinstance(policy, DetectWhenLostPolicy)
    assert policy.max_targets == n and isinstance(policy.max_targets, int)
    assert policy.threshold == pytest.approx(t)
    assert policy.name == canonical
    assert make_policy(canonical).name == canonical  # the name round-trips


FORM = r"detect-when-lost\[-nN\]\[-tT\]"


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("detect-when-lost-x4", FORM),
        ("detect-when-lost-n4-n2", FORM),  # twice
        ("detect-when-lost-t0.5-t0.7", FORM),
        ("detect-when-lost-nfour", FORM),
        ("detect-when-lost-n", FORM),
        ("detect-when-lost-", FORM),
        ("detect-when-lost-n4.5", "whole number"),
        ("detect-when-lost-n0", "max targets must be >= 1"),
        ("detect-when-lost-t1.5", r"threshold must be in \[0, 1\]"),
        ("detect-when-lost-t-0.2", FORM),
    ],
)
def test_bad_names_raise(name: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_policy(name)


def test_the_policy_validates() -> None:
    with pytest.raises(ValueError, match="threshold"):
        DetectWhenLostPolicy(-0.1)
    with pytest.raises(ValueError, match="max targets"):
        DetectWhenLostPolicy(0.5, 0)


def test_an_infinite_target_count_is_a_bad_name() -> None:
    with pytest.raises(ValueError, match=FORM + "|whole number"):
        make_policy("detect-when-lost-ninf")


def test_every_default_sweep_point_is_a_policy() -> None:
    """The default sweep once named detect-when-lost-0.3 / -0.7 / -0.9 (an old threshold form the
    parser rejects: `heedful bench` raised ValueError at that point of its sweep)."""
    for points in SWEEPS.values():
        for name in points:
            make_policy(name.partition("@")[0])
    dwl = [make_policy(name) for name in SWEEPS["detect-when-lost"]]
    assert all(isinstance(p, DetectWhenLostPolicy) for p in dwl)
    assert [p.name for p in dwl] == SWEEPS["detect-when-lost"]  # canonical names
