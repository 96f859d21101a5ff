"""COCO AP of hand-made streams (heedful.bench.coco over faster_coco_eval); every number derived by hand.

COCO's AP is the precision interpolated at 101 recall thresholds 0, .01, .., 1 (the best precision at
any recall >= the threshold, 0 past the highest recall reached), averaged. So predictions that are all
right, on half of the frames (one person each), reach recall 0.5 with precision 1: thresholds 0 .. .50
score 1, .51 .. 1 score 0, AP = 51 / 101.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from heedful.bench.coco import (
    MISSING_XY,
    BoxFrame,
    PoseFrame,
    box_ap,
    coco_keypoint_results,
    coco_results,
    keypoint_ap,
)
from heedful.layouts import COCO17, oks

HALF = 51 / 101
P = "person"
BOX = (0.0, 0.0, 100.0, 200.0)  # area 20000
SIG = COCO17.sigma_array


def boxes(*rows: tuple[float, ...], cls: str | list[str] = P, score: list[float] | None = None) -> BoxFrame:
    names = [cls] * len(rows) if isinstance(cls, str) else cls
    xyxy = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return BoxFrame(xyxy, np.array(names, dtype=str), None if score is None else np.array(score))


def no_boxes() -> BoxFrame:
    return BoxFrame(np.zeros((0, 4)), np.array([], dtype=str))


def scored(frames: list[BoxFrame], score: float = 0.9) -> list[BoxFrame]:
    return [BoxFrame(f.xyxy, f.category, np.full(len(f.xyxy), score)) for f in frames]


# A 17-point pose inside BOX (points 6 px apart and away from the edges).
POSE = np.stack([np.linspace(10.0, 90.0, 17), np.linspace(10.0, 190.0, 17)], axis=1)


def people(
    *xys: np.ndarray, visible: np.ndarray | None = None, score: list[float] | None = None, box=BOX
) -> PoseFrame:
    xy = np.array(xys, dtype=np.float64).reshape(-1, 17, 2)
    vis = np.ones(xy.shape[:2], bool) if visible is None else np.asarray(visible, bool).reshape(xy.shape[:2])
    bx = np.tile(np.asarray(box, dtype=np.float64), (len(xy), 1))
    return PoseFrame(xy, vis, bx, None if score is None else np.array(score))


def no_people() -> PoseFrame:
    return PoseFrame(np.zeros((0, 17, 2)), np.zeros((0, 17), bool), np.zeros((0, 4)))


# --- boxes ---------------------------------------------------------------------------------------------


def test_perfect_boxes_score_one():
    ref = [boxes(BOX, (200.0, 10.0, 260.0, 90.0)), boxes((5.0, 5.0, 50.0, 50.0), cls="car"), no_boxes()]
    assert box_ap(ref, scored(ref)) == {"ap": 1.0, "ap50": 1.0, "ar100": 1.0}


def test_predictions_on_half_the_frames():
    ref = [boxes(BOX) for _ in range(4)]
    pred = scored(ref[:2]) + [no_boxes(), no_boxes()]
    r = box_ap(ref, pred)
    assert r["ar100"] == pytest.approx(0.5, abs=1e-9)  # 2 of 4 found, at every IoU threshold
    assert r["ap"] == pytest.approx(HALF, abs=1e-9)
    assert r["ap50"] == pytest.approx(HALF, abs=1e-9)


def test_ghost_box_lowers_ap_but_not_recall():
    # Frames 0, 1: one person each, found exactly (score .9). Frame 2: no reference, a ghost scored .95.
    # In score order: FP, TP, TP -> precision 0, 1/2, 2/3 at recall 0, 1/2, 1; interpolated 2/3 everywhere.
    ref = [boxes(BOX), boxes(BOX), no_boxes()]
    pred = [boxes(BOX, score=[0.9]), boxes(BOX, score=[0.9]), boxes(BOX, score=[0.95])]
    r = box_ap(ref, pred)
    assert r["ap"] == pytest.approx(2 / 3, abs=1e-9)
    assert r["ap50"] == pytest.approx(2 / 3, abs=1e-9)
    assert r["ar100"] == pytest.approx(1.0, abs=1e-9)
    # scored below the true ones the ghost costs nothing (precision 1 up to recall 1)
    pred[2] = boxes(BOX, score=[0.5])
    assert box_ap(ref, pred)["ap"] == pytest.approx(1.0, abs=1e-9)


def test_shifted_box_counts_at_low_iou_thresholds_only():
    # Shifted by dx along x, IoU = (100 - dx) / (100 + dx): dx = 24 -> 76 / 124 = 0.613 (0.6 itself sits on
    # COCO's threshold grid, where float rounding would decide). Matched at .50, .55, .60 of the ten
    # thresholds: AP@.5 = 1, AP@[.5:.95] = (1 + 1 + 1 + 0 * 7) / 10 = 0.3, and so is AR.
    ref = [boxes((0.0, 0.0, 100.0, 100.0))]
    pred = [boxes((24.0, 0.0, 124.0, 100.0), score=[0.9])]
    r = box_ap(ref, pred)
    assert r["ap50"] == pytest.approx(1.0, abs=1e-9)
    assert r["ap"] == pytest.approx(0.3, abs=1e-9)
    assert r["ar100"] == pytest.approx(0.3, abs=1e-9)


def test_class_not_in_reference_is_ignored():
    ref = [boxes(BOX), boxes(BOX)]
    dog = (300.0, 300.0, 350.0, 350.0)
    pred = [
        boxes(BOX, dog, cls=[P, "dog"], score=[0.9, 0.99]),
        boxes(dog, BOX, cls=["dog", P], score=[0.99, 0.9]),
    ]
    assert box_ap(ref, pred) == {"ap": 1.0, "ap50": 1.0, "ar100": 1.0}
    # asked for, a class without reference boxes has no AP (COCO: -1), so it does not enter the mean
    assert box_ap(ref, pred, categories=[P, "dog"])["ap"] == pytest.approx(1.0, abs=1e-9)


def test_categories_restrict_the_reference_too():
    # the reference car is never found, but cars are not evaluated
    ref = [boxes(BOX, (200.0, 0.0, 300.0, 50.0), cls=[P, "car"])]
    pred = [boxes(BOX, score=[0.9])]
    assert box_ap(ref, pred, categories=[P])["ap"] == pytest.approx(1.0, abs=1e-9)
    # by default both classes count: person AP 1, car AP 0 -> mean 0.5; AR (1 + 0) / 2
    r = box_ap(ref, pred)
    assert r["ap"] == pytest.approx(0.5, abs=1e-9) and r["ar100"] == pytest.approx(0.5, abs=1e-9)


def test_no_reference_gives_none_and_no_prediction_gives_zero():
    none = {"ap": None, "ap50": None, "ar100": None}
    assert box_ap([no_boxes(), no_boxes()], [boxes(BOX, score=[0.9]), no_boxes()]) == none
    assert box_ap([], []) == none
    assert box_ap([boxes(BOX)], [no_boxes()]) == {"ap": 0.0, "ap50": 0.0, "ar100": 0.0}
    # a prediction of another class only: nothing left to load either
    assert box_ap([boxes(BOX)], [boxes(BOX, cls="dog", score=[0.9])])["ap"] == 0.0


def test_coco_results_entries():
    pred = [no_boxes(), boxes((10.0, 20.0, 40.0, 60.0), BOX, cls=["dog", P], score=[0.5, 0.8])]
    assert coco_results(pred, {P: 7}) == [
        {"image_id": 2, "category_id": 7, "bbox": [0.0, 0.0, 100.0, 200.0], "score": 0.8}
    ]
    assert coco_results(pred, {"dog": 1, P: 2})[0]["bbox"] == [10.0, 20.0, 30.0, 40.0]


def test_box_errors():
    with pytest.raises(ValueError, match="reference has 1 frames, predicted has 2"):
        box_ap([boxes(BOX)], [no_boxes(), no_boxes()])
    with pytest.raises(ValueError, match="predicted frame 0 has score None"):
        box_ap([boxes(BOX)], [boxes(BOX)])
    with pytest.raises(ValueError, match="predicted frame 1 has score None"):
        coco_results([no_boxes(), boxes(BOX)], {P: 1})
    with pytest.raises(ValueError, match=r"BoxFrame.xyxy must have shape \(n, 4\)"):
        BoxFrame(np.zeros((2, 3)), np.array([P, P]))
    with pytest.raises(ValueError, match=r"BoxFrame.category must have shape \(2,\)"):
        BoxFrame(np.zeros((2, 4)), np.array([P]))
    with pytest.raises(ValueError, match="x2 >= x1"):
        boxes((10.0, 0.0, 5.0, 10.0))
    with pytest.raises(ValueError, match=r"BoxFrame.score must have shape \(1,\)"):
        boxes(BOX, score=[0.9, 0.8])
    with pytest.raises(ValueError, match="class names"):
        BoxFrame(np.zeros((1, 4)), np.array([3]))
    with pytest.raises(ValueError, match="categories must be distinct"):
        box_ap([boxes(BOX)], [no_boxes()], categories=[P, P])


# --- keypoints -----------------------------------------------------------------------------------------


def test_exact_poses_score_one():
    ref = [people(POSE), people(POSE, POSE + 200.0, box=(0.0, 0.0, 300.0, 400.0)), no_people()]
    pred = [
        people(POSE, score=[0.9]),
        people(POSE, POSE + 200.0, score=[0.9, 0.8], box=(0, 0, 300, 400)),
        no_people(),
    ]
    assert keypoint_ap(ref, pred, SIG) == {"ap": 1.0, "ap50": 1.0}


def test_poses_on_half_the_frames():
    ref = [people(POSE) for _ in range(4)]
    pred = [people(POSE, score=[0.9]), people(POSE, score=[0.9]), no_people(), no_people()]
    r = keypoint_ap(ref, pred, SIG)
    assert r["ap"] == pytest.approx(HALF, abs=1e-9) and r["ap50"] == pytest.approx(HALF, abs=1e-9)


def test_subset_scores_only_its_keypoints():
    # exact on 0..4 (the face), 300 px off elsewhere: on the face OKS 1; over all 17 points
    # OKS = (5 * 1 + 12 * exp(-e)) / 17 with e >= 300**2 / (8 * .107**2 * 20000) ~ 49, so ~ 5 / 17 < .5.
    face = np.arange(5)
    wrong = POSE.copy()
    wrong[5:] += 300.0
    ref, pred = [people(POSE)], [people(wrong, score=[0.9])]
    assert keypoint_ap(ref, pred, SIG, keypoints=face) == {"ap": 1.0, "ap50": 1.0}
    assert keypoint_ap(ref, pred, SIG) == {"ap": 0.0, "ap50": 0.0}
    # and the other way round on the rest of the body
    assert keypoint_ap(ref, pred, SIG, keypoints=np.arange(5, 17)) == {"ap": 0.0, "ap50": 0.0}


def test_invisible_predicted_keypoints_are_misses():
    # Exact coordinates, but the prediction has only 0..4: COCO would score the coordinates, we must not.
    # OKS = 5 / 17 < .5 -> AP 0; with all 17 present AP 1.
    has = np.zeros(17, bool)
    has[:5] = True
    ref = [people(POSE)]
    assert keypoint_ap(ref, [people(POSE, visible=has, score=[0.9])], SIG) == {"ap": 0.0, "ap50": 0.0}
    assert keypoint_ap(ref, [people(POSE, score=[0.9])], SIG) == {"ap": 1.0, "ap50": 1.0}
    # on the subset it has, it is exact
    assert (
        keypoint_ap(ref, [people(POSE, visible=has, score=[0.9])], SIG, keypoints=np.arange(5))["ap"] == 1.0
    )
    # missing coordinates may be nan
    xy = POSE.copy()
    xy[5:] = np.nan
    assert keypoint_ap(ref, [people(xy, visible=has, score=[0.9])], SIG, keypoints=np.arange(5))["ap"] == 1.0


def test_ghost_pose_without_keypoints_is_still_a_false_positive():
    # A prediction with no keypoint at all (every point at MISSING_XY) on a frame without reference, scored
    # above the true ones: FP, TP, TP as for boxes -> AP 2/3. (Its area is its box's, within COCO's "all".)
    ref = [people(POSE), people(POSE), no_people()]
    ghost = people(POSE, visible=np.zeros(17, bool), score=[0.95])
    pred = [people(POSE, score=[0.9]), people(POSE, score=[0.9]), ghost]
    assert keypoint_ap(ref, pred, SIG)["ap"] == pytest.approx(2 / 3, abs=1e-9)


def test_reference_without_visible_keypoints_is_ignored():
    # Person B is labelled on the body only; on the face subset it has no visible point: COCO ignores it
    # (not to be found; the prediction on it, OKS 1 against its box region, counts neither way).
    body_only = np.ones(17, bool)
    body_only[:5] = False
    b_xy = POSE + np.array([200.0, 0.0])
    b_box = (200.0, 0.0, 300.0, 200.0)
    ref = [
        PoseFrame(
            np.stack([POSE, b_xy]), np.stack([np.ones(17, bool), body_only]), np.array([BOX, b_box]), None
        )
    ]
    pred_a = people(POSE, score=[0.9])
    pred_ab = PoseFrame(
        np.stack([POSE, b_xy]), np.ones((2, 17), bool), np.array([BOX, b_box]), np.array([0.9, 0.99])
    )
    face = np.arange(5)
    assert keypoint_ap(ref, [pred_a], SIG, keypoints=face) == {"ap": 1.0, "ap50": 1.0}
    assert keypoint_ap(ref, [pred_ab], SIG, keypoints=face) == {"ap": 1.0, "ap50": 1.0}
    # over all points B counts: found by pred_ab, missed by pred_a (recall 1/2 -> 51/101)
    assert keypoint_ap(ref, [pred_ab], SIG)["ap"] == pytest.approx(1.0, abs=1e-9)
    assert keypoint_ap(ref, [pred_a], SIG)["ap"] == pytest.approx(HALF, abs=1e-9)
    # nobody visible on the subset: nothing to find
    only_b = PoseFrame(b_xy[None], body_only[None], np.array([b_box]))
    assert keypoint_ap([only_b], [pred_a], SIG, keypoints=face) == {"ap": None, "ap50": None}


def _direct_oks(shift: float) -> float:
    """COCO's OKS of POSE shifted by (shift, 0) against POSE, box area 100 * 200, COCO-17 sigmas."""
    e = shift**2 / (2.0 * 20000.0 * (2.0 * SIG) ** 2)
    return float(np.mean(np.exp(-e)))


def test_oks_threshold_matches_direct_computation():
    lo, hi = 0.0, 100.0  # bisect the shift where the direct OKS crosses 0.5 (OKS falls with the shift)
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if _direct_oks(mid) > 0.5 else (lo, mid)
    ref = [people(POSE)]
    for shift, want_ap50 in ((0.98 * lo, 1.0), (1.02 * lo, 0.0)):
        direct = _direct_oks(shift)
        assert direct == pytest.approx(oks(POSE + [shift, 0.0], POSE, np.ones(17), 20000.0, SIG), abs=1e-12)
        assert (direct > 0.5) == (want_ap50 == 1.0) and abs(direct - 0.5) < 0.05
        r = keypoint_ap(ref, [people(POSE + [shift, 0.0], score=[0.9])], SIG)
        assert r["ap50"] == want_ap50
        # just above .5 it passes the .50 threshold only (of ten): AP = 0.1
        assert r["ap"] == pytest.approx(0.1 * want_ap50, abs=1e-9)


def test_no_reference_and_no_prediction():
    assert keypoint_ap([no_people()], [people(POSE, score=[0.9])], SIG) == {"ap": None, "ap50": None}
    # an empty frame may be built with any keypoint count
    empty0 = PoseFrame(np.zeros((0, 0, 2)), np.zeros((0, 0), bool), np.zeros((0, 4)))
    assert keypoint_ap([empty0, people(POSE)], [people(POSE, score=[0.9]), empty0], SIG)["ap"] == 0.0
    assert keypoint_ap([people(POSE)], [no_people()], SIG) == {"ap": 0.0, "ap50": 0.0}


def test_coco_keypoint_results_entries():
    has = np.ones(17, bool)
    has[3] = False
    (entry,) = coco_keypoint_results([no_people(), people(POSE, visible=has, score=[0.7])], category_id=1)
    assert entry["image_id"] == 2 and entry["category_id"] == 1 and entry["score"] == 0.7
    assert entry["bbox"] == [0.0, 0.0, 100.0, 200.0]
    kp = np.array(entry["keypoints"]).reshape(17, 3)
    assert kp[3].tolist() == [MISSING_XY, MISSING_XY, 0.0]
    assert np.array_equal(kp[has, :2], POSE[has]) and set(kp[has, 2]) == {2.0}
    # MISSING_XY is far enough for an exact 0 even against a 10^4 px box with the widest COCO-17 sigma
    assert math.exp(-(2 * (MISSING_XY - 1e4) ** 2) / (2 * 1e8 * (2 * SIG.max()) ** 2)) == 0.0


def test_keypoint_errors():
    sig16 = SIG[:16]
    pose16 = PoseFrame(np.zeros((1, 16, 2)), np.ones((1, 16), bool), np.array([BOX]), np.array([0.9]))
    with pytest.raises(ValueError, match="reference has 17, predicted has 16, sigmas has 17"):
        keypoint_ap([people(POSE)], [pose16], SIG)
    with pytest.raises(ValueError, match="reference has 17, predicted has 17, sigmas has 16"):
        keypoint_ap([people(POSE)], [people(POSE, score=[0.9])], sig16)
    with pytest.raises(ValueError, match="reference has 1 frames, predicted has 0"):
        keypoint_ap([people(POSE)], [], SIG)
    with pytest.raises(ValueError, match="predicted frame 0 has score None"):
        keypoint_ap([people(POSE)], [people(POSE)], SIG)
    with pytest.raises(ValueError, match="differing keypoint counts"):
        keypoint_ap(
            [people(POSE), PoseFrame(np.zeros((1, 16, 2)), np.ones((1, 16), bool), np.array([BOX]))],
            [no_people(), no_people()],
            SIG,
        )
    for bad in (np.array([0, 17]), np.array([1, 1]), np.array([], dtype=int), np.array([0.0, 1.0])):
        with pytest.raises(ValueError, match=r"keypoints must be distinct integer indices in \[0, 17\)"):
            keypoint_ap([people(POSE)], [people(POSE, score=[0.9])], SIG, keypoints=bad)
    with pytest.raises(ValueError, match="sigmas must be a 1-D array"):
        keypoint_ap([people(POSE)], [people(POSE, score=[0.9])], -SIG)
    with pytest.raises(ValueError, match=r"PoseFrame.xy must have shape \(n, K, 2\)"):
        PoseFrame(np.zeros((1, 17)), np.ones((1, 17), bool), np.array([BOX]))
    with pytest.raises(ValueError, match="PoseFrame.visible must be bool"):
        PoseFrame(np.zeros((1, 17, 2)), np.full((1, 17), 0.9), np.array([BOX]))
    with pytest.raises(ValueError, match="finite at visible keypoints"):
        PoseFrame(np.full((1, 17, 2), np.nan), np.ones((1, 17), bool), np.array([BOX]))
    with pytest.raises(ValueError, match=r"PoseFrame.box must have shape \(1, 4\)"):
        PoseFrame(np.zeros((1, 17, 2)), np.ones((1, 17), bool), np.zeros((2, 4)))


def test_library_output_is_silenced(capsys):
    ref = [people(POSE), people(POSE)]
    keypoint_ap(ref, [people(POSE, score=[0.9]), no_people()], SIG)
    box_ap([boxes(BOX)], [boxes(BOX, score=[0.9])])
    assert capsys.readouterr() == ("", "")


def test_ignored_reference_boxes_are_neither_found_nor_false_positives() -> None:
    a, b = np.array([[0.0, 0.0, 100.0, 200.0]]), np.array([[300.0, 300.0, 340.0, 360.0]])
    person = np.array(["person"])
    pred = [BoxFrame(a, person, np.array([0.5])), BoxFrame(b, person, np.array([0.9]))]
    ignored = [BoxFrame(a, person), BoxFrame(b, person, ignore=np.array([True]))]
    assert box_ap(ignored, pred)["ap"] == pytest.approx(1.0)
    nothing = [BoxFrame(a, person), BoxFrame(np.zeros((0, 4)), np.zeros(0, dtype=str))]
    assert box_ap(nothing, pred)["ap"] == pytest.approx(0.5)  # the same box is a false positive there
    # a class with only ignored boxes is no class to score; nothing to find at all -> None
    assert box_ap([BoxFrame(b, person, ignore=np.array([True]))], [pred[1]])["ap"] is None
    with pytest.raises(ValueError, match="ignore"):
        BoxFrame(a, person, ignore=np.array([1]))
