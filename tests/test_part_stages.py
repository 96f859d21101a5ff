"""The whole body as three stages (body, hands, face), each scheduled on its own and merged into
COCO-WholeBody-133 for the record (stages/parts.py), on a real clip with hands in view."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from heedful.bench.policies import IntervalPolicy
from heedful.config import Config
from heedful.io.sources import open_source
from heedful.layouts import COCO_WHOLEBODY133
from heedful.pipeline import FrameRecord, Pipeline
from heedful.stages import plugins
from heedful.stages.base import in_dependency_order
from heedful.stages.parts import build_part_stages, merge_wholebody
from heedful.types import Poses

pytest.importorskip("mediapipe")
PARTS = ["body", "hands", "face"]


def _run(shared_data: Path, frames: int, **kwargs: object) -> tuple[Pipeline, list[FrameRecord]]:
    from heedful.modules.registry import build_detector

    detector = build_detector("auto", shared_data / "models")
    pipe = Pipeline(detector, None, Config(), stages=build_part_stages(PARTS), **kwargs)  # type: ignore[arg-type]
    records = []
    with open_source(shared_data / "gt" / "tfjs_pose_squats" / "pose_squats.mp4") as source:
        for i, frame in enumerate(source):
            if i >= frames:
                break
            records.append(pipe.step(frame))
    return pipe, records


@pytest.mark.slow
def test_each_part_is_scheduled_on_its_own_and_merged(shared_data: Path) -> None:
    pipe, records = _run(shared_data, 40)
    assert list(pipe.stages) == ["detector", "body", "hands", "face"]  # each after what it needs
    assert all(set(r.decisions) == {"detector", *PARTS} for r in records)
    runs = {name: [i for i, r in enumerate(records) if name in r.ran] for name in PARTS}
    assert all(runs.values()), runs
    assert runs["hands"] != runs["body"] or runs["face"] != runs["body"], (
        "parts refreshed on their own frames"
    )
    assert runs["body"][0] <= min(runs["hands"][0], runs["face"][0])  # the crops come from the body
    last = records[-1]
    assert last.poses is not None and last.poses.layout is COCO_WHOLEBODY133 and len(last.poses) == 1
    xy, conf = last.poses.xy[0], last.poses.confidence[0]
    assert (conf[:17] > 0.3).sum() >= 12 and (conf[23:91] > 0).all()  # body and face
    # each hand on its own side's wrist, on the frames where body and hands ran together (parts
    # carried from different frames may lag each other) and the hands are apart (the squat clasps
    # them in front of the body at times: which hand is whose is moot there)
    checks = []
    for record in records:
        assert record.poses is None or record.poses.layout is COCO_WHOLEBODY133
        if record.poses is None or not len(record.poses) or not {"body", "hands"} <= set(record.ran):
            continue
        xy, conf = record.poses.xy[0], record.poses.confidence[0]
        if np.linalg.norm(xy[9] - xy[10]) < 150:
            continue
        for root, wrist, other in ((91, 9, 10), (112, 10, 9)):
            if conf[root] > 0:
                near, far = np.linalg.norm(xy[root] - xy[wrist]), np.linalg.norm(xy[root] - xy[other])
                checks.append((record.index, root, near < 40 < far))
    assert len(checks) >= 2 and all(ok for *_, ok in checks), checks
    found = [
        r for r in records if r.poses is not None and len(r.poses) and r.poses.confidence[0, 91:].max() > 0
    ]
    assert found, "a hand of the squatting person"
    # each part learned its own carry scale from its runs (the whole body's drift constants
    # do not hold for a face carried with its head, or hands moving on their own)
    # (per keypoint group: the body stage's body, the face's face, each hand on its own)
    learned = {name: pipe.policy._parts[name].drift for name in PARTS}  # type: ignore[attr-defined]
    scales = {
        "body": learned["body"].scale_of("body"),
        "face": learned["face"].scale_of("face"),
        "hand": max(learned["hands"].scales, key=lambda d: d.runs).scale,  # the side seen most
    }
    assert all(d.runs > 0 for d in learned.values()) and len({round(v, 6) for v in scales.values()}) == 3
    line = last.to_dict()
    assert line["poses"][0]["layout"] == "coco_wholebody133" and set(line["decisions"]) == {
        "detector",
        *PARTS,
    }


@pytest.mark.slow
def test_a_baseline_runs_every_part_on_its_frames(shared_data: Path) -> None:
    _, records = _run(shared_data, 9, policy=IntervalPolicy(3))
    for i, record in enumerate(records):  # the detector's frames, once there is a person to run on
        assert set(record.ran) == ({"detector", *PARTS} if i % 3 == 0 and record.tracks else set()) or (
            i == 0 and record.ran == ["detector"]
        ), (i, record.ran)


def test_the_parts_are_named_and_checked() -> None:
    assert plugins.parse_modules("detector,body,hands,face") == ["detector", "body", "hands", "face"]
    with pytest.raises(ValueError, match="pose is the whole body already"):
        plugins.parse_modules("detector,pose,hands")
    hands_only = [s for s in build_part_stages(["hands"])]
    with pytest.raises(ValueError, match="depends on body, which is not scheduled"):
        in_dependency_order(hands_only)
    assert merge_wholebody({}) is None


@pytest.mark.slow
def test_heedful_run_writes_the_parts_as_the_whole_body(shared_data: Path, tmp_path: Path) -> None:
    import json

    import jsonschema

    from heedful.cli import main
    from heedful.io.records import schema

    clip = shared_data / "clips" / "carphone-seated.mp4"
    argv = ["run", "--source", str(clip), "--out", str(tmp_path / "o"), "--quiet", "--max-frames", "20"]
    costs = "detector=20,body=40,hands=30,face=25"  # fixed: a repeatable schedule, the parts too
    assert main([*argv, "--modules", "detector,body,hands,face", "--costs", costs]) == 0
    lines = [json.loads(x) for x in (tmp_path / "o" / "frames.jsonl").read_text().splitlines()]
    validator = jsonschema.Draft202012Validator(schema())
    for line in lines:
        validator.validate(line)
    stream = lines[0]["stream"]
    assert (
        stream["pose_layout"]["name"] == "coco_wholebody133"
        and len(stream["pose_layout"]["keypoint_names"]) == 133
    )
    assert set(stream["modules"]) == {"detector", *PARTS}
    assert any(p["layout"] == "coco_wholebody133" for x in lines for p in x["poses"])
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert set(summary["modules"]) == {"detector", *PARTS}
    assert {k: v["cost_estimate_ms"] for k, v in summary["modules"].items()} == {
        "detector": 20.0, "body": 40.0, "hands": 30.0, "face": 25.0
    }  # fmt: skip
    from heedful.api import parse_costs

    with pytest.raises(
        ValueError, match="unknown module 'elbow'; modules: detector, pose, body, hands, face"
    ):
        parse_costs("detector=20,elbow=3")


def test_the_merged_whole_bodys_score_keeps_each_parts_trust() -> None:
    """merge_wholebody: each of the 133 points is trusted as its part's carry left it (the part's
    score over its mean confidence), so a carried face lowers the merged score by its share."""
    from heedful.layouts import get_layout

    body, face = get_layout("mediapipe33"), get_layout("wholebody_face68")
    ids = np.array([5])
    fresh_body = Poses(np.ones((1, 33, 2)), np.full((1, 33), 0.8), body, np.array([[0, 0, 9, 9.0]]), ids)
    carried_face = Poses(np.ones((1, 68, 2)), np.full((1, 68), 0.8), face, np.array([[0, 0, 9, 9.0]]), ids,
                         estimated=np.array([True]), score=np.array([0.2]))  # fmt: skip
    merged = merge_wholebody({"body": fresh_body, "face": carried_face})
    assert merged is not None
    conf = merged.confidence[0]
    expected = (conf[:23].sum() + conf[23:91].sum() * 0.2 / 0.8) / 133
    assert merged.score[0] == pytest.approx(expected)
    assert merge_wholebody({"body": fresh_body}).score[0] == pytest.approx(conf[:23].sum() / 133)
