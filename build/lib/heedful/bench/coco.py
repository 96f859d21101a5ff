"""COCO-style AP of a stream's boxes and poses, computed by ``faster_coco_eval`` (not re-implemented here).

A stream is a sequence of frames; frame ``i`` becomes COCO image id ``i + 1`` (every frame is an image,
so a prediction on a frame with no reference is a false positive). Boxes are ``xyxy`` float pixels,
converted to COCO's ``xywh``.

* :func:`box_ap` — COCO bbox evaluation (``iouType="bbox"``): ``{"ap": AP@[.50:.95], "ap50": AP@.50,
  "ar100": AR@100}``, area range "all", at most 100 predictions per frame and class (the highest scored).
  Matching is COCO's: per frame and class, predictions in decreasing score take the unmatched reference
  of highest IoU >= the threshold; AP is the 101-point interpolated precision averaged over recall
  thresholds (and over the ten IoU thresholds .50:.05:.95 for ``ap``), then over classes that have a
  reference box. The classes are ``categories`` (default: every class name in the reference, sorted);
  reference boxes and predictions of other classes are dropped (COCO ignores them too).
* :func:`keypoint_ap` — COCO keypoint evaluation (``iouType="keypoints"``): ``{"ap", "ap50"}``, one
  category ``"person"``, the same greedy matching with OKS instead of IoU:
  ``OKS = mean over the reference's visible keypoints of exp(-d**2 / (2 * area * (2 * sigma)**2))``
  with ``area`` the reference box's area. COCO's keypoint summary keeps at most **20** predictions per
  frame (``maxDets=[20]``), not 100. ``keypoints`` (an index subset, e.g. the face of a 133-point layout)
  restricts the evaluation to those keypoints and their sigmas, as COCO-WholeBody's per-part evaluation
  does. A reference person with no visible keypoint (in the subset) is an "ignore" region (COCO's
  ``num_keypoints == 0`` rule): it is not to be found, and a prediction matched to it counts neither way.
* :func:`coco_results` / :func:`coco_keypoint_results` — the COCO results-JSON entries of predictions.
  COCO reads no visibility on predicted keypoints, so a keypoint the prediction does not have is written
  at ``(MISSING_XY, MISSING_XY)``, far outside any image: its OKS term is exactly 0 (a miss) for any
  reference box up to 10⁴ px a side. Each keypoint entry carries the predicted box, so COCO's ``loadRes``
  takes its bbox branch and the prediction's area is that box's (not the keypoints' extent).

Each metric is None when the reference holds nothing to find (no box / no person with a visible
keypoint); with something to find and no prediction at all it is 0.0. Library output is silenced.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from faster_coco_eval import COCO, COCOeval_faster

MISSING_XY = -1.0e5  # coordinate of a predicted keypoint the prediction does not have
PERSON = "person"


def _quiet(*_args: Any, **_kwargs: Any) -> None:
    """A print function that prints nothing (faster_coco_eval's ``print_function``)."""


def _box_array(value: Any, n: int | None, what: str) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.size == 0 and (n is None or n == 0):
        a = a.reshape(0, 4)
    if a.ndim != 2 or a.shape[1] != 4 or (n is not None and a.shape[0] != n):
        want = f"({'n' if n is None else n}, 4)"
        raise ValueError(f"{what} must have shape {want} (xyxy), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be finite, got {a[~np.all(np.isfinite(a), axis=1)].tolist()}")
    bad = (a[:, 2] < a[:, 0]) | (a[:, 3] < a[:, 1])
    if np.any(bad):
        raise ValueError(f"{what} rows must have x2 >= x1 and y2 >= y1 (xyxy), got {a[bad].tolist()}")
    return a


def _score_array(value: Any, n: int, what: str) -> np.ndarray | None:
    if value is None:
        return None
    s = np.asarray(value, dtype=np.float64)
    if s.size == 0 and n == 0:
        s = s.reshape(0)
    if s.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError(f"{what} must be finite, got {s.tolist()}")
    return s


@dataclass(frozen=True, eq=False)
class BoxFrame:
    """One frame's boxes: ``xyxy`` (n, 4) float pixels, ``category`` (n,) class names, ``score`` (n,)
    (None for a reference), ``ignore`` (n,) bool (references only: regions neither to be found nor
    to be penalised, COCO's ``iscrowd`` regions). The arrays are converted (float64, str, bool) and
    checked on construction."""

    xyxy: np.ndarray
    category: np.ndarray
    score: np.ndarray | None = None
    ignore: np.ndarray | None = None

    def __post_init__(self) -> None:
        xyxy = _box_array(self.xyxy, None, "BoxFrame.xyxy")
        n = xyxy.shape[0]
        cat = np.asarray(self.category)
        if cat.shape != (n,):
            raise ValueError(f"BoxFrame.category must have shape ({n},) like xyxy, got {cat.shape}")
        names = cat.tolist()
        if not all(isinstance(c, str) for c in names):
            raise ValueError(f"BoxFrame.category must hold class names (str), got {names}")
        object.__setattr__(self, "xyxy", xyxy)
        object.__setattr__(self, "category", np.asarray(names, dtype=str).reshape(n))
        object.__setattr__(self, "score", _score_array(self.score, n, "BoxFrame.score"))
        if self.ignore is not None:
            ignore = np.asarray(self.ignore)
            if ignore.shape != (n,) or ignore.dtype != bool:
                raise ValueError(
                    f"BoxFrame.ignore must be a bool array of shape ({n},), got {ignore.dtype} {ignore.shape}"
                )
            object.__setattr__(self, "ignore", ignore)


@dataclass(frozen=True, eq=False)
class PoseFrame:
    """One frame's people: ``xy`` (n, K, 2) float pixels, ``visible`` (n, K) bool (a reference's labelled
    keypoints / the keypoints a prediction has; coordinates of the others are not read and may be nan),
    ``box`` (n, 4) xyxy (a reference's box area is its OKS scale), ``score`` (n,) (predictions only)."""

    xy: np.ndarray
    visible: np.ndarray
    box: np.ndarray
    score: np.ndarray | None = None

    def __post_init__(self) -> None:
        xy = np.asarray(self.xy, dtype=np.float64)
        if xy.ndim != 3 or xy.shape[2] != 2:
            raise ValueError(f"PoseFrame.xy must have shape (n, K, 2), got {xy.shape}")
        n, k = xy.shape[:2]
        vis = np.asarray(self.visible)
        if vis.shape != (n, k):
            raise ValueError(f"PoseFrame.visible must have shape ({n}, {k}) like xy, got {vis.shape}")
        if vis.dtype != np.bool_ and not np.issubdtype(vis.dtype, np.integer):
            raise ValueError(
                f"PoseFrame.visible must be bool (or integer COCO flags, > 0 visible), got dtype {vis.dtype}; "
                "threshold confidences first"
            )
        vis = vis > 0
        if not np.all(np.isfinite(xy[vis])):
            raise ValueError("PoseFrame.xy must be finite at visible keypoints")
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "visible", vis)
        object.__setattr__(self, "box", _box_array(self.box, n, "PoseFrame.box"))
        object.__setattr__(self, "score", _score_array(self.score, n, "PoseFrame.score"))


def _xywh(b: np.ndarray) -> list[float]:
    x1, y1, x2, y2 = (float(v) for v in b)
    return [x1, y1, x2 - x1, y2 - y1]


def _check_lengths(reference: Sequence[Any], predicted: Sequence[Any]) -> None:
    if len(reference) != len(predicted):
        raise ValueError(
            f"reference and predicted must have one entry per frame: reference has {len(reference)} "
            f"frames, predicted has {len(predicted)}"
        )


def _scores(frame: BoxFrame | PoseFrame, i: int) -> np.ndarray:
    """A predicted frame's scores; an empty frame may leave them None."""
    if frame.score is None and len(frame.xy if isinstance(frame, PoseFrame) else frame.xyxy) == 0:
        return np.zeros(0)
    if frame.score is None:
        raise ValueError(f"predicted frame {i} has score None; predictions need a score per box / person")
    return frame.score


def coco_results(predicted: Sequence[BoxFrame], category_ids: dict[str, int]) -> list[dict[str, Any]]:
    """COCO results-JSON entries ``{image_id, category_id, bbox (xywh), score}`` of ``predicted``
    (frame ``i`` -> image ``i + 1``); boxes of classes not in ``category_ids`` are dropped."""
    out: list[dict[str, Any]] = []
    for i, frame in enumerate(predicted):
        scores = _scores(frame, i)
        for box, name, score in zip(frame.xyxy, frame.category.tolist(), scores.tolist()):
            if name in category_ids:
                out.append(
                    {
                        "image_id": i + 1,
                        "category_id": int(category_ids[name]),
                        "bbox": _xywh(box),
                        "score": score,
                    }
                )
    return out


def coco_keypoint_results(predicted: Sequence[PoseFrame], category_id: int = 1) -> list[dict[str, Any]]:
    """COCO keypoint results-JSON entries ``{image_id, category_id, keypoints, score, bbox}``:
    ``keypoints`` is ``[x, y, v] * K`` with ``v = 2`` where the prediction has the keypoint and ``v = 0``
    (at ``MISSING_XY``, so COCO, which reads no ``v`` on predictions, scores it as a miss) where not."""
    out: list[dict[str, Any]] = []
    for i, frame in enumerate(predicted):
        scores = _scores(frame, i)
        for xy, vis, box, score in zip(frame.xy, frame.visible, frame.box, scores.tolist()):
            kp = np.column_stack([np.where(vis[:, None], xy, MISSING_XY), np.where(vis, 2.0, 0.0)])
            out.append(
                {
                    "image_id": i + 1,
                    "category_id": int(category_id),
                    "keypoints": kp.reshape(-1).tolist(),
                    "score": score,
                    "bbox": _xywh(box),
                }
            )
    return out


def _evaluate(gt: dict[str, Any], results: list[dict[str, Any]], **kwargs: Any) -> dict[str, float]:
    """faster_coco_eval's ``stats_as_dict`` for ground truth ``gt`` and ``results`` (non-empty), silenced."""
    coco_gt = COCO(gt, print_function=_quiet)
    coco_dt = coco_gt.loadRes(results)
    coco_dt.print_function = _quiet
    ev = COCOeval_faster(coco_gt, coco_dt, print_function=_quiet, **kwargs)
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    return dict(ev.stats_as_dict)


def _value(x: float) -> float | None:
    """A COCO summary number; COCO writes -1 where nothing was there to find."""
    return None if x < 0 else float(x)


def reference_ignored(frame: BoxFrame) -> list[bool]:
    """Per box of a reference frame: whether it is a region to ignore."""
    return [False] * len(frame.xyxy) if frame.ignore is None else frame.ignore.tolist()


def box_ap(
    reference: Sequence[BoxFrame], predicted: Sequence[BoxFrame], categories: Sequence[str] | None = None
) -> dict[str, float | None]:
    """COCO bbox ``{"ap": AP@[.50:.95], "ap50": AP@.50, "ar100": AR@100}`` of ``predicted`` against
    ``reference`` (one entry per frame); see the module docstring for the rules. None values when the
    reference holds no box of the evaluated classes."""
    _check_lengths(reference, predicted)
    names = (
        sorted({c for f in reference for c, ign in zip(f.category.tolist(), reference_ignored(f)) if not ign})
        if categories is None
        else list(categories)
    )
    if not all(isinstance(c, str) for c in names) or len(set(names)) != len(names):
        raise ValueError(f"categories must be distinct class names (str), got {names}")
    ids = {name: j + 1 for j, name in enumerate(names)}
    anns: list[dict[str, Any]] = []
    for i, frame in enumerate(reference):
        for box, name, ign in zip(frame.xyxy, frame.category.tolist(), reference_ignored(frame)):
            if name in ids:
                x, y, w, h = _xywh(box)
                anns.append(
                    {
                        "id": len(anns) + 1,  # COCO reads id 0 as "unmatched"
                        "image_id": i + 1,
                        "category_id": ids[name],
                        "bbox": [x, y, w, h],
                        "area": w * h,
                        "iscrowd": int(ign),  # a crowd region: matched predictions are ignored
                    }
                )
    results = coco_results(predicted, ids)
    if not any(a["iscrowd"] == 0 for a in anns):
        return {"ap": None, "ap50": None, "ar100": None}
    if not results:
        return {"ap": 0.0, "ap50": 0.0, "ar100": 0.0}
    gt = {
        "images": [{"id": i + 1} for i in range(len(reference))],
        "annotations": anns,
        "categories": [{"id": j, "name": name} for name, j in ids.items()],
    }
    s = _evaluate(gt, results, iouType="bbox")
    # maxDets [1, 10, 100]: the library labels AR@100 "AR_third"
    return {"ap": _value(s["AP_all"]), "ap50": _value(s["AP_50"]), "ar100": _value(s["AR_third"])}


def _keypoint_count(frames: Sequence[PoseFrame], what: str) -> int | None:
    """The K of the non-empty frames (None when all are empty); ValueError when they differ."""
    ks = sorted({f.xy.shape[1] for f in frames if f.xy.shape[0] > 0})
    if len(ks) > 1:
        raise ValueError(f"{what} frames have differing keypoint counts {ks}")
    return ks[0] if ks else None


def keypoint_ap(
    reference: Sequence[PoseFrame],
    predicted: Sequence[PoseFrame],
    sigmas: np.ndarray,
    keypoints: np.ndarray | None = None,
) -> dict[str, float | None]:
    """COCO keypoint ``{"ap": AP@OKS[.50:.95], "ap50": AP@OKS.50}`` of ``predicted`` against ``reference``
    (one entry per frame) with per-keypoint OKS ``sigmas`` (K,), over the index subset ``keypoints`` when
    given; see the module docstring for the rules. None values when no reference person has a visible
    keypoint (in the subset)."""
    _check_lengths(reference, predicted)
    sig = np.asarray(sigmas, dtype=np.float64)
    if sig.ndim != 1 or not (np.all(np.isfinite(sig)) and np.all(sig > 0)):
        raise ValueError(f"sigmas must be a 1-D array of finite values > 0, got {sig.tolist()}")
    k_ref, k_pred = _keypoint_count(reference, "reference"), _keypoint_count(predicted, "predicted")
    if any(k is not None and k != sig.size for k in (k_ref, k_pred)):
        raise ValueError(
            f"keypoint counts differ: reference has {k_ref}, predicted has {k_pred}, sigmas has {sig.size}"
        )
    idx = np.arange(sig.size) if keypoints is None else np.asarray(keypoints)
    if (
        idx.ndim != 1
        or idx.size == 0
        or not np.issubdtype(idx.dtype, np.integer)
        or np.any((idx < 0) | (idx >= sig.size))
        or np.unique(idx).size != idx.size
    ):
        raise ValueError(
            f"keypoints must be distinct integer indices in [0, {sig.size}), got {np.asarray(keypoints).tolist()}"
        )

    anns: list[dict[str, Any]] = []
    for i, frame in enumerate(reference):
        if frame.xy.shape[0] == 0:  # an empty frame may have any K
            continue
        for xy, vis, box in zip(frame.xy[:, idx], frame.visible[:, idx], frame.box):
            x, y, w, h = _xywh(box)
            kp = np.column_stack([np.where(vis[:, None], xy, 0.0), np.where(vis, 2.0, 0.0)])
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": i + 1,
                    "category_id": 1,
                    "keypoints": kp.reshape(-1).tolist(),
                    "num_keypoints": int(vis.sum()),  # 0: COCO ignores this person
                    "bbox": [x, y, w, h],
                    "area": w * h,
                    "iscrowd": 0,
                }
            )
    sub = [
        PoseFrame(f.xy[:, idx], f.visible[:, idx], f.box, f.score) if f.xy.shape[0] > 0 else f
        for f in predicted
    ]
    results = coco_keypoint_results(sub, category_id=1)
    if not any(a["num_keypoints"] > 0 for a in anns):
        return {"ap": None, "ap50": None}
    if not results:
        return {"ap": 0.0, "ap50": 0.0}
    gt = {
        "images": [{"id": i + 1} for i in range(len(reference))],
        "annotations": anns,
        "categories": [{"id": 1, "name": PERSON}],
    }
    s = _evaluate(gt, results, iouType="keypoints", kpt_oks_sigmas=sig[idx].tolist())
    return {"ap": _value(s["AP_all"]), "ap50": _value(s["AP_50"])}
