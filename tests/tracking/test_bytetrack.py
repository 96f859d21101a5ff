"""The ByteTrack yardstick behind heedful's tracker interface (supervision 0.30.x)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("supervision")

from heedful.tracking.bytetrack import ByteTrackTracker  # noqa: E402
from heedful.types import Detections  # noqa: E402

DT = 1.0 / 10


def dets(boxes: list[list[float]], scores: list[float] | None = None) -> Detections:
    n = len(boxes)
    return Detections(np.array(boxes, float).reshape(-1, 4), scores or [0.9] * n, [0] * n, ["person"] * n)


def walk(k: int) -> list[list[float]]:
    return [[10 + 5 * k, 10, 50 + 5 * k, 110], [300 - 5 * k, 20, 340 - 5 * k, 120]]


def test_ids_hold_for_two_walkers_and_boxes_are_the_detections() -> None:
    tr = ByteTrackTracker(frame_rate=10)
    first = tr.update(dets(walk(0)), 0.0)
    assert sorted(first.born) == sorted(tr.ids.tolist()) and len(tr) == 2
    ids = dict(zip(tr.xyxy[:, 0].round().tolist(), tr.ids.tolist()))
    for k in range(1, 20):
        tr.predict(DT)
        res = tr.update(dets(walk(k)), k * DT)
        assert res.born == [] and res.died == [] and len(res.matched) == 2
    left = tr.ids[np.argmin(tr.xyxy[:, 0])]
    assert left == ids[10.0]
    np.testing.assert_allclose(
        np.sort(tr.xyxy, axis=0), np.sort(np.array(walk(19), float), axis=0), atol=1e-3
    )
    assert tr.hits.tolist() == [20, 20] and tr.observed.all()


def test_a_track_not_matched_is_not_reported_and_low_scores_start_none() -> None:
    tr = ByteTrackTracker(frame_rate=10)
    tr.update(dets(walk(0)), 0.0)
    res = tr.update(dets(walk(1)[:1]), DT)
    assert len(res.died) == 1 and len(tr) == 1
    before = tr.ids.tolist()
    tr.update(dets(walk(2)[:1] + [[500, 300, 540, 400]], [0.9, 0.3]), 2 * DT)  # 0.3: below activation
    assert tr.ids.tolist() == before


def test_snapshot_and_restore_replay_the_same_ids() -> None:
    tr = ByteTrackTracker(frame_rate=10)
    tr.update(dets(walk(0)), 0.0)
    snap = tr.snapshot()
    a = tr.update(dets(walk(1)), DT)
    tr.restore(snap)
    b = tr.update(dets(walk(1)), DT)
    assert a.matched == b.matched and a.born == b.born


def test_bad_frame_rate_is_refused() -> None:
    with pytest.raises(ValueError, match="frame_rate"):
        ByteTrackTracker(frame_rate=0)


def test_frames_with_nothing_to_track() -> None:
    """A frame with no detection, or only ones too weak to start a track: supervision returns
    detections with no data, and the yardstick tracks nothing (found by the full benchmark: a
    clip whose first frames are empty)."""
    tr = ByteTrackTracker(10.0)
    assert tr.update(Detections.empty(), 0.0).born == []
    weak = Detections(np.array([[10.0, 10.0, 50.0, 90.0]]), [0.2], [0], ["person"])
    assert tr.update(weak, 0.1).born == [] and len(tr) == 0
