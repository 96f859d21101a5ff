"""The module boundary's validator: what is clean, what is repaired (and said so), what is rejected."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.layouts import COCO17, COCO_WHOLEBODY133
from heedful.modules.validate import check_detections, check_poses
from heedful.types import Detections, Poses

W, H = 100, 80


def dets(rows: list[list[float]], scores: list[float] | None = None) -> Detections:
    """Detections built valid, then given ``rows`` and ``scores`` as a broken backend would."""
    n = len(rows)
    d = Detections(
        np.zeros((n, 4)), np.full(n, 0.9), np.zeros(n, dtype=np.int64), np.array(["person"] * n, dtype=object)
    )
    d.xyxy = np.array(rows, dtype=float).reshape(n, -1) if n else np.zeros((0, 4))
    if scores is not None:
        d.score = np.array(scores, dtype=float)
    return d


GOOD = [10.0, 10.0, 30.0, 40.0]


def _strings() -> Detections:
    d = dets([GOOD])
    d.xyxy = np.array([["a", "b", "c", "d"]], dtype=object)
    return d


def test_clean_output_passes_as_it_is() -> None:
    d = dets([GOOD, [0.0, 0.0, W, H], [5.0, 5.0, 5.0, 5.0]])  # zero-area inside the frame is not garbage
    checked = check_detections(d, W, H)
    assert checked.output is d and checked.reason == "" and checked.keep is None
    assert not checked.rejected and not checked.repaired
    empty = Detections.empty()
    assert check_detections(empty, W, H).output is empty


@pytest.mark.parametrize(
    "rows, scores, reason, kept",
    [
        ([GOOD, [np.nan, 1, 2, 3]], None, "dropped 1 of 2 boxes (1 NaN or infinite)", [0]),
        ([GOOD, [1, 2, np.inf, 3]], None, "dropped 1 of 2 boxes (1 NaN or infinite)", [0]),
        ([GOOD, GOOD], [0.5, np.nan], "dropped 1 of 2 boxes (1 NaN or infinite)", [0]),
        ([[30, 10, 10, 40], GOOD], None, "dropped 1 of 2 boxes (1 inverted)", [1]),
        ([GOOD, [200, 10, 220, 40], [-50, -50, -10, -10]], None, "dropped 2 of 3 boxes (2 wholly outside the frame)", [0]),
        ([GOOD, [-20, 10, 30, 90]], None, "clipped 1 box into the 100x80 frame", [0, 1]),
        ([GOOD], [1.5], "clipped 1 score into [0, 1]", [0]),
        ([[np.nan] * 4, [30, 10, 10, 40], [-5, 70, 120, 95], GOOD], [0.9, 0.9, -0.2, 0.9],
         "dropped 2 of 4 boxes (1 NaN or infinite, 1 inverted); clipped 1 box into the 100x80 frame; "
         "clipped 1 score into [0, 1]", [2, 3]),
    ],
)  # fmt: skip
def test_partly_bad_detections_are_repaired(
    rows: list[list[float]], scores: list[float] | None, reason: str, kept: list[int]
) -> None:
    checked = check_detections(dets(rows, scores), W, H)
    assert checked.repaired and checked.reason == reason
    assert checked.keep is not None and checked.keep.tolist() == kept
    out = checked.output
    assert isinstance(out, Detections) and len(out) == len(kept)
    assert np.isfinite(out.xyxy).all() and (out.xyxy >= 0).all()
    assert (out.xyxy[:, [0, 2]] <= W).all() and (out.xyxy[:, [1, 3]] <= H).all()
    assert ((out.score >= 0) & (out.score <= 1)).all()


@pytest.mark.parametrize(
    "make, reason",
    [
        (lambda: [GOOD], "expected Detections, got list"),
        (lambda: None, "expected Detections, got NoneType"),
        (lambda: dets([[np.nan, 1, 2, 3]]), "its only box is bad (1 NaN or infinite)"),
        (lambda: dets([[30, 10, 10, 40], [200, 0, 300, 10]]), "all 2 boxes bad (1 inverted, 1 wholly outside the frame)"),
        (lambda: dets([[1, 2, 3, 4, 5]]), "boxes of shape (1, 5), expected (n, 4)"),
        (lambda: dets([GOOD, GOOD], [0.9]), "score of shape (1,) for 2 boxes"),
        (lambda: _strings(), "arrays that are not numbers"),
    ],
)  # fmt: skip
def test_malformed_detections_are_rejected(make, reason: str) -> None:  # type: ignore[no-untyped-def]
    checked = check_detections(make(), W, H)
    assert checked.rejected and checked.output is None
    assert checked.reason.startswith(reason), checked.reason


def poses(n: int, layout=COCO17) -> Poses:  # type: ignore[no-untyped-def]
    k = layout.num_keypoints
    rng = np.random.default_rng(0)
    return Poses(rng.uniform(5, 60, (n, k, 2)), np.full((n, k), 0.8), layout, track_id=np.arange(1, n + 1))


def test_clean_poses_pass_as_they_are() -> None:
    p = poses(2)
    assert check_poses(p, COCO17, 2, W, H).output is p
    edge = poses(1)
    edge.xy[0, 0] = [-2.5 * W, 3.2 * H]  # a leg extrapolated below the frame (MediaPipe does): plausible
    assert check_poses(edge, COCO17, 1, W, H).output is edge


def test_partly_bad_poses_are_repaired() -> None:
    p = poses(3)
    p.xy[1, 4, 1] = np.nan
    p.confidence[2, 0] = 1.7
    p.xy[0, 3] = [50 * W, 0.0]
    checked = check_poses(p, COCO17, 3, W, H)
    assert checked.reason == (
        "dropped 1 of 3 poses (1 NaN or infinite); clipped 1 confidence into [0, 1]; "
        "1 keypoint more than 10 frame sizes outside it set to not produced"
    )
    assert checked.keep is not None and checked.keep.tolist() == [0, 2]
    out = checked.output
    assert isinstance(out, Poses) and out.track_id.tolist() == [1, 3]
    assert out.confidence[0, 3] == 0.0 and out.confidence[1, 0] == 1.0
    assert np.isfinite(out.xy).all() and out.layout is COCO17


@pytest.mark.parametrize(
    "make, crops, reason",
    [
        (lambda: poses(2, COCO_WHOLEBODY133), 2, "keypoints in layout coco_wholebody133 (133 keypoints), expected coco17 (17 keypoints)"),
        (lambda: poses(3), 2, "keypoints of shape (3, 17, 2), expected (2, 17, 2) for 2 crops"),
        (lambda: poses(1), 1, None),
        (lambda: "poses", 1, "expected Poses, got str"),
    ],
)  # fmt: skip
def test_malformed_poses_are_rejected(make, crops: int, reason: str | None) -> None:  # type: ignore[no-untyped-def]
    p = make()
    if reason is None:  # every row bad
        p.xy[0, 0, 0] = np.inf
        reason = "its only pose is bad (1 NaN or infinite)"
    checked = check_poses(p, COCO17, crops, W, H)
    assert checked.rejected and checked.reason == reason


def test_confidence_shape_mismatch_is_rejected() -> None:
    p = poses(2)
    p.confidence = np.full((2, 16), 0.5)
    assert check_poses(p, COCO17, 2, W, H).reason == "confidences of shape (2, 16), expected (2, 17)"
