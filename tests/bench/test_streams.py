"""Streaming outputs (heedful.bench.streams.write_streams) of a small hand-made stream."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hand_traces import make_trace, pose_in

from heedful.bench.coco import MISSING_XY
from heedful.bench.mot import read_mot_txt
from heedful.bench.streams import write_streams
from heedful.bench.trace import Trace
from heedful.layouts import COCO17
from heedful.pipeline import FrameRecord
from heedful.runtime.replay import SimFrame
from heedful.types import Poses

A = (0.0, 0.0, 100.0, 200.0)
E = (300.0, 10.0, 400.0, 210.0)
C = (150.0, 300.0, 170.0, 340.0)
D = (200.5, 300.25, 220.5, 340.25)


def _track(tid: int, box: tuple[float, ...], name: str, score: float) -> dict[str, Any]:
    return {"id": tid, "xyxy": list(box), "class": name, "class_id": 0, "score": score, "measured": True}


def _frame(index: int, tracks: list[dict[str, Any]], poses: Poses | None) -> SimFrame:
    record = FrameRecord(index, index / 10.0, [], {}, tracks, poses, 1.0)
    return SimFrame(
        index=index, t=index / 10.0, started=[], wanted=[], arrived=[], pose_started=[], pose_wanted=[],
        sched_ms=1.0, run_ms={}, age_ms={}, record=record,
    )  # fmt: skip


def _trace(layout: str | None = "coco17") -> Trace:
    return make_trace([{"dets": [(A, 0.9, "person")]}] * 3, layout=layout)


XY_A = pose_in(A)[0].astype(np.float64)
XY_E = pose_in(E)[0].astype(np.float64)


def _stream() -> list[SimFrame]:
    conf_a = np.full(17, 0.9)
    conf_a[16] = 0.0  # a keypoint the pose does not have
    pose_a = Poses(XY_A[None], conf_a[None], COCO17, box=np.array([A]), track_id=np.array([3]))
    # frame 2: E's pose, and a pose with no keypoint at all (nobody: left out)
    pose_e = Poses(
        np.stack([XY_E, XY_A]), np.stack([np.full(17, 0.5), np.zeros(17)]), COCO17,
        box=np.array([E, A]), track_id=np.array([4, 3]),
    )  # fmt: skip
    return [
        _frame(0, [_track(3, A, "person", 0.9), _track(5, C, "bottle", 0.8)], pose_a),
        _frame(1, [], Poses.empty(COCO17)),
        _frame(2, [_track(6, D, "cup", 0.6), _track(4, E, "person", 0.75)], pose_e),
    ]


def _load(path: Path) -> Any:
    return json.loads(path.read_text(encoding="utf-8"))


def test_tracks_txt_holds_the_person_tracks_one_based(tmp_path: Path) -> None:
    folder = write_streams(tmp_path / "out", _stream(), _trace())
    assert folder == tmp_path / "out"
    lines = (folder / "tracks.txt").read_text().splitlines()
    assert lines == [
        "1,3,0.00,0.00,100.00,200.00,0.90,-1,-1,-1",
        "3,4,300.00,10.00,100.00,200.00,0.75,-1,-1,-1",
    ]
    frames = read_mot_txt(folder / "tracks.txt", 3)
    assert [f.ids.tolist() for f in frames] == [[3], [], [4]]
    np.testing.assert_allclose(frames[0].xyxy, [A])
    np.testing.assert_allclose(frames[2].xyxy, [E])
    assert frames[1].xyxy.shape == (0, 4)


def test_detections_json_is_coco_results_of_every_track(tmp_path: Path) -> None:
    folder = write_streams(tmp_path, _stream(), _trace())
    dets = _load(folder / "detections.json")
    expected = [
        {"image_id": 1, "category_id": 1, "bbox": [0.0, 0.0, 100.0, 200.0], "score": 0.9},
        {"image_id": 1, "category_id": 2, "bbox": [150.0, 300.0, 20.0, 40.0], "score": 0.8},
        {"image_id": 3, "category_id": 3, "bbox": [200.5, 300.25, 20.0, 40.0], "score": 0.6},
        {"image_id": 3, "category_id": 1, "bbox": [300.0, 10.0, 100.0, 200.0], "score": 0.75},
    ]
    assert len(dets) == len(expected)
    for got, want in zip(dets, expected):
        assert set(got) == set(want)
        assert (got["image_id"], got["category_id"]) == (want["image_id"], want["category_id"])
        assert got["bbox"] == pytest.approx(want["bbox"]) and got["score"] == pytest.approx(want["score"])
    categories = _load(folder / "categories.json")
    assert categories["categories"] == [
        {"id": 1, "name": "person"},
        {"id": 2, "name": "bottle"},
        {"id": 3, "name": "cup"},
    ]
    assert categories["keypoints"] == {"layout": "coco17", "names": list(COCO17.names)}


def test_keypoints_json_has_k_triples_with_v0_for_missing(tmp_path: Path) -> None:
    folder = write_streams(tmp_path, _stream(), _trace())
    entries = _load(folder / "keypoints.json")
    assert [(e["image_id"], e["category_id"]) for e in entries] == [(1, 1), (3, 1)]  # the empty pose left out
    first, second = (np.array(e["keypoints"]).reshape(17, 3) for e in entries)
    assert all(len(e["keypoints"]) == 17 * 3 for e in entries)
    np.testing.assert_allclose(first[:16, :2], XY_A[:16])
    assert first[:16, 2].tolist() == [2.0] * 16
    assert first[16].tolist() == [MISSING_XY, MISSING_XY, 0.0]
    np.testing.assert_allclose(second[:, :2], XY_E)
    assert second[:, 2].tolist() == [2.0] * 17
    assert entries[0]["score"] == pytest.approx(0.9 * 16 / 17)  # the mean keypoint confidence
    assert entries[1]["score"] == pytest.approx(0.5)
    assert entries[0]["bbox"] == pytest.approx([0.0, 0.0, 100.0, 200.0])
    assert entries[1]["bbox"] == pytest.approx([300.0, 10.0, 100.0, 200.0])


def test_no_layout_no_keypoints(tmp_path: Path) -> None:
    folder = write_streams(tmp_path, _stream()[:2], _trace(layout=None))
    assert not (folder / "keypoints.json").exists()
    assert "keypoints" not in _load(folder / "categories.json")
    assert len(_load(folder / "detections.json")) == 2


def test_an_inverted_person_box_is_written_empty_not_refused(tmp_path: Path) -> None:
    inverted = (A[2], A[3], A[0], A[1])
    stream = [_frame(0, [_track(2, inverted, "person", 0.5)], None)]
    folder = write_streams(tmp_path, stream, _trace(layout=None))
    assert (folder / "tracks.txt").read_text().splitlines() == ["1,2,100.00,200.00,0.00,0.00,0.50,-1,-1,-1"]
    (frame,) = read_mot_txt(folder / "tracks.txt", 1)
    assert frame.ids.tolist() == [2]
    np.testing.assert_allclose(frame.xyxy, [(100.0, 200.0, 100.0, 200.0)])
