"""Relevant tracks are drawn distinguishably: a thicker box and a filled corner marker."""

from __future__ import annotations

import numpy as np

from heedful.io.annotate import annotate


def _track(relevant: bool | None) -> dict:
    track = {"id": 2, "xyxy": [50, 60, 250, 180], "class": "cup", "score": 0.9, "relevance": 0.7}
    if relevant is not None:
        track["relevant"] = relevant
    return track


def _edge_width(out: np.ndarray) -> int:
    """Painted columns around the left edge (x = 50) at mid-height."""
    return int(np.any(out[120, 40:60] != 0, axis=1).sum())


def test_relevant_tracks_are_thicker_and_marked() -> None:
    img = np.zeros((240, 320, 3), np.uint8)
    plain, yes, no = (annotate(img, [_track(r)], [], [], [], [], None) for r in (None, True, False))
    assert _edge_width(no) < _edge_width(plain) < _edge_width(yes)
    corner = (slice(63, 65), slice(246, 248))  # inside the top-right corner, under the triangle
    assert np.any(yes[corner] != 0) and not np.any(plain[corner] != 0) and not np.any(no[corner] != 0)
