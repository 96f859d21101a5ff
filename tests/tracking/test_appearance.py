"""The tracker's appearance cue: colour signatures, re-identification of lost tracks, the veto."""

from __future__ import annotations

import numpy as np

from heedful.tracking import appearance
from heedful.tracking.tracker import Tracker, TrackerParams
from heedful.types import Detections

DT = 0.1
RED, BLUE, GREEN = (200, 40, 40), (40, 40, 200), (40, 180, 60)


def scene(people: list[tuple[list[float], tuple[int, int, int]]]) -> np.ndarray:
    """A grey image with each person a box: a shirt of their colour over trousers of its half
    brightness."""
    image = np.full((240, 320, 3), 120, np.uint8)
    for (x1, y1, x2, y2), colour in people:
        mid = int((y1 + y2) / 2)
        image[int(y1) : mid, int(x1) : int(x2)] = colour
        image[mid : int(y2), int(x1) : int(x2)] = tuple(c // 2 for c in colour)
    return image


def dets(boxes: list[list[float]]) -> Detections:
    n = len(boxes)
    return Detections(np.array(boxes, float).reshape(-1, 4), [0.9] * n, [0] * n, ["person"] * n)


def test_signatures_tell_colours_apart_and_keep_a_person() -> None:
    a = scene([([20, 20, 60, 120], RED), ([200, 20, 240, 120], BLUE)])
    b = scene([([30, 40, 70, 140], RED)])
    sig_a = appearance.signatures(a, np.array([[20, 20, 60, 120], [200, 20, 240, 120]], float))
    sig_b = appearance.signatures(b, np.array([[30, 40, 70, 140]], float))
    d = appearance.distance(sig_a, sig_b)[:, 0]
    assert d[0] < 0.05 and d[1] > 0.9
    np.testing.assert_allclose(np.linalg.norm(sig_a, axis=1), 1.0, atol=1e-5)
    outside = appearance.signatures(a, np.array([[400, 400, 450, 450]], float))
    assert not outside.any() and appearance.distance(outside, sig_b)[0, 0] == 1.0


def run(tr: Tracker, frames: list[list[tuple[list[float], tuple[int, int, int]]]], t0: float = 0.0) -> list:
    results = []
    for k, people in enumerate(frames):
        if k or t0:
            tr.predict(DT)
        results.append(tr.update(dets([b for b, _ in people]), t0 + k * DT, None, scene(people)))
    return results


def test_a_lost_person_is_found_again_far_from_where_they_were_lost() -> None:
    """Red stands still, is missed for two runs (hidden), then reappears 60 px away: no IoU with
    the lost box, but the same colours nearby: the same id. Without the cue, a new id."""
    for cue, same in ((True, True), (False, False)):
        tr = Tracker(TrackerParams(max_misses=2, appearance=cue))
        red = [([100, 60, 140, 180], RED)]
        run(tr, [red, red, red])
        run(tr, [[], []], t0=0.3)
        (res,) = run(tr, [[([160, 60, 200, 180], RED)]], t0=0.5)
        assert (res.born == [1]) is same and (len(res.born) == 1)


def test_a_newcomer_of_other_colours_gets_its_own_id() -> None:
    tr = Tracker(TrackerParams(max_misses=2))
    red = [([100, 60, 140, 180], RED)]
    run(tr, [red, red, red])
    run(tr, [[], []], t0=0.3)
    (res,) = run(tr, [[([160, 60, 200, 180], BLUE)]], t0=0.5)
    assert res.born == [2]


def test_the_veto_keeps_a_track_off_a_person_of_other_colours() -> None:
    """Green is matched where red was: IoU alone would continue red's track."""
    for cue, continued in ((True, False), (False, True)):
        tr = Tracker(TrackerParams(appearance=cue))
        red = ([100, 60, 140, 180], RED)
        run(tr, [[red], [red]])
        (res,) = run(tr, [[([104, 60, 144, 180], GREEN)]], t0=0.2)
        assert (res.matched == [(1, 0)]) is continued


def test_signatures_follow_a_match_and_a_tracker_without_images_has_none() -> None:
    tr = Tracker()
    red = ([100, 60, 140, 180], RED)
    run(tr, [[red]])
    assert tr.signed.tolist() == [True]
    plain = Tracker()
    plain.update(dets([red[0]]), 0.0)
    assert plain.signed.tolist() == [False] and not plain.signature.any()
