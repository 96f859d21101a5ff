"""Per-person pose decisions (the heedful policy) against the whole-frame decision."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.config import Config
from heedful.pipeline import Pipeline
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
