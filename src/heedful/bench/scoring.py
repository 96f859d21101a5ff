"""The streaming metrics that count every error: COCO AP, keypoint AP, and tracking metrics.

Streaming rule (Li et al., "Towards Streaming Perception", ECCV 2020): at the time of frame ``i``
the state the system holds then (the latest finished results, fused and predicted: a
:class:`~heedful.runtime.replay.SimFrame`'s record) is scored against frame ``i``'s reference.

- **Boxes against the ``always`` trace** (``stream_ap``, ``stream_ap50``): COCO bbox AP
  (:func:`heedful.bench.coco.box_ap`, faster-coco-eval) of the tracks in use, scored by their
  track score, against the trace's confident detections (score >= ``NeedParams.score_hi``) of every
  class held for at least ``MIN_CLASS_SUPPORT_S`` of video, or a tenth of the scored video when
  that is shorter (its confident boxes times the frame period, summed over the frames scored: a
  class seen on a few frames decides a third of a three-class mean by luck; since 2026-12-24),
  the mean over those classes; ``stream_ap_all_classes``
  is the mean over every class, as before. A missed object lowers recall, a ghost track (a
  person who left, still tracked) is a false positive.
- **Boxes against human labels** (``stream_ap_gt``, ``stream_ap50_gt``): the same AP of the
  person tracks against the MOTChallenge boxes to be matched (conf 1). The labels marked to
  ignore (conf 0) are left out and nothing is removed from the tracks, as TrackEval's MOT15
  preprocessing does (heedful.bench.mot): a track on an ignored person is a false positive.
- **Tracking against human labels** (``mota``, ``idf1``, ``hota`` and their parts, ID switches
  per 100 frames among them): TrackEval's CLEAR, Identity and HOTA on the person tracks' boxes and
  ids (:func:`heedful.bench.mot.tracking_metrics`).
- **Poses against the ``always`` trace** (``stream_pose_ap``, ``stream_pose_ap50`` and per part
  ``stream_pose_ap_parts``): COCO keypoint AP (:func:`heedful.bench.coco.keypoint_ap`) with the
  layout's sigmas of the poses in use (scored by their ``score``: the mean keypoint confidence,
  decayed by the carry for a carried pose, since 2026-12-25; before, a carried pose kept the
  confidence extrapolated from its last two runs, which ranked stale poses at random) against the
  trace's poses (keypoints with confidence > ``NeedParams.conf_min``; OKS area: the crop box's);
  the parts are the layout's groups (COCO-WholeBody: body, foot, face, left and right hand), each
  with its own keypoints and sigmas, as COCO-WholeBody's evaluation does. A person without a pose
  in use is a miss, a pose on nobody a false positive.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from heedful.bench import coco, mot
from heedful.bench.trace import PERSON, Trace
from heedful.runtime.replay import SimFrame

# a class enters the box AP's class mean once held for this long in all (object-seconds of
# confident reference boxes: one object seen for a second, or two for half a second each), or for
# this share of the scored video when that is shorter
MIN_CLASS_SUPPORT_S = 1.0
MIN_CLASS_SUPPORT_SHARE = 0.1


def supported_classes(
    refs: Sequence[coco.BoxFrame],
    times: Sequence[float],
    min_s: float = MIN_CLASS_SUPPORT_S,
    min_share: float = MIN_CLASS_SUPPORT_SHARE,
) -> list[str]:
    """The classes of ``refs`` (one frame each, at ``times`` s) held for at least ``min_s`` s of
    video, or ``min_share`` of the video's duration when that is less: each confident (not
    ignored) reference box counts its frame's duration (the time to the next frame; the median
    frame time for the last, or 0 with one frame)."""
    t = np.asarray(times, float)
    dt = np.diff(t)
    last = float(np.median(dt)) if len(dt) else 0.0
    durations = np.append(dt, last)
    min_s = min(min_s, min_share * float(durations.sum()))
    held: dict[str, float] = {}
    for frame, d in zip(refs, durations.tolist()):
        for c, ign in zip(frame.category.tolist(), coco.reference_ignored(frame)):
            if not ign:
                held[c] = held.get(c, 0.0) + d
    return sorted(c for c, s in held.items() if s >= min_s - 1e-9)


def _proper(xyxy: np.ndarray) -> np.ndarray:
    """Boxes with an inverted side (a track whose predicted size went negative) made empty there:
    they score as false positives (IoU 0), never as errors."""
    out = np.array(xyxy, dtype=np.float64).reshape(-1, 4)
    out[:, 2:] = np.maximum(out[:, 2:], out[:, :2])
    return out


def track_boxes(frame: SimFrame) -> coco.BoxFrame:
    """The tracks in use on ``frame`` (boxes, class names, track scores)."""
    tracks = frame.record.tracks
    if not tracks:
        return coco.BoxFrame(np.zeros((0, 4)), np.zeros(0, dtype=object), np.zeros(0))
    return coco.BoxFrame(
        _proper(np.array([d["xyxy"] for d in tracks], dtype=np.float64)),
        np.array([str(d["class"]) for d in tracks], dtype=object),
        np.array([float(d.get("score", 1.0)) for d in tracks], dtype=np.float64),
    )


def person_tracks(frame: SimFrame) -> tuple[mot.MotFrame, np.ndarray]:
    """The person tracks in use on ``frame``: ids and boxes, and their scores."""
    people = [d for d in frame.record.tracks if str(d["class"]) == PERSON]
    ids = np.array([int(d["id"]) for d in people], dtype=np.int64)
    xyxy = _proper(np.array([d["xyxy"] for d in people], dtype=np.float64))
    return mot.MotFrame(ids, xyxy), np.array([float(d.get("score", 1.0)) for d in people])


def reference_boxes(trace: Trace, score_hi: float) -> list[coco.BoxFrame]:
    """The ``always`` trace's detections, per frame: the confident ones (score >= ``score_hi``) to
    be found, the faint ones (the detector's threshold <= score < ``score_hi``) as regions to
    ignore (module docstring)."""
    names = trace.class_names
    out = []
    for k in range(len(trace)):
        s = slice(int(trace.det_offsets[k]), int(trace.det_offsets[k + 1]))
        faint = trace.det_score[s] < score_hi
        out.append(coco.BoxFrame(trace.det_xyxy[s], names[trace.det_class[s]], ignore=faint))
    return out


def reference_poses(trace: Trace, conf_min: float) -> list[coco.PoseFrame]:
    """The ``always`` trace's poses, per frame: keypoints above ``conf_min`` visible; a crop whose
    pose has none is nobody (left out)."""
    out = []
    for k in range(len(trace)):
        s = slice(int(trace.crop_offsets[k]), int(trace.crop_offsets[k + 1]))
        visible = trace.pose_conf[s] > conf_min
        keep = visible.any(axis=1)
        out.append(
            coco.PoseFrame(trace.pose_xy[s][keep].astype(np.float64), visible[keep], trace.crop_xyxy[s][keep])
        )
    return out


def policy_poses(frame: SimFrame, k: int) -> coco.PoseFrame:
    """The poses in use on ``frame``: keypoints with confidence > 0 visible, scored by the pose's
    ``score`` (its mean keypoint confidence, times for a carried pose the share of its credit the
    carry is expected to have kept: types.Poses); a pose with none is nobody (left out)."""
    poses = frame.record.poses
    if poses is None or not len(poses):
        return coco.PoseFrame(np.zeros((0, k, 2)), np.zeros((0, k), bool), np.zeros((0, 4)), np.zeros(0))
    visible = poses.confidence > 0
    keep = visible.any(axis=1)
    return coco.PoseFrame(
        np.asarray(poses.xy, np.float64)[keep],
        visible[keep],
        _proper(np.asarray(poses.box, np.float64)[keep]),
        np.asarray(poses.score, np.float64)[keep],
    )


def stream_scores(
    frames: Sequence[SimFrame],
    trace: Trace,
    score_hi: float,
    conf_min: float,
    labels: mot.MotSequence | None = None,
) -> dict[str, Any]:
    """Every streaming metric of the module docstring for one policy's ``frames``."""
    idx = [f.index for f in frames]
    ref_boxes = reference_boxes(trace, score_hi)
    out: dict[str, Any] = {}
    refs_b, held = [ref_boxes[i] for i in idx], [track_boxes(f) for f in frames]
    every = coco.box_ap(refs_b, held)
    out["stream_ap_all_classes"] = every["ap"]
    classes = sorted(
        {c for f in refs_b for c, ign in zip(f.category.tolist(), coco.reference_ignored(f)) if not ign}
    )
    supported = supported_classes(refs_b, [f.t for f in frames])
    if supported == classes:  # every class held long enough: the same evaluation
        ap = every
    else:
        ap = coco.box_ap(refs_b, held, supported) if supported else {"ap": None, "ap50": None}
    out["stream_ap"], out["stream_ap50"] = ap["ap"], ap["ap50"]
    out["stream_ap_by_class"] = {c: coco.box_ap(refs_b, held, [c])["ap"] for c in classes}
    out["stream_ap_person"] = out["stream_ap_by_class"].get(PERSON)
    layout = trace.layout
    if layout is not None:
        k = layout.num_keypoints
        ref = reference_poses(trace, conf_min)
        refs = [ref[i] for i in idx]
        pred = [policy_poses(f, k) for f in frames]
        sigmas = layout.sigma_array
        whole = coco.keypoint_ap(refs, pred, sigmas)
        out["stream_pose_ap"], out["stream_pose_ap50"] = whole["ap"], whole["ap50"]
        if len(layout.group_names) > 1:
            out["stream_pose_ap_parts"] = {
                g: coco.keypoint_ap(refs, pred, sigmas, layout.group(g))["ap"] for g in layout.group_names
            }
    if labels is not None:
        gt = [labels.frames[i] for i in idx]
        ignored = [labels.ignored[i] for i in idx]
        tracks = []
        preds = []
        for f in frames:
            frame, scores = person_tracks(f)
            tracks.append(frame)
            preds.append(coco.BoxFrame(frame.xyxy, np.full(len(frame.ids), PERSON, dtype=object), scores))
        gt_boxes = [coco.BoxFrame(g.xyxy, np.full(len(g.ids), PERSON, dtype=object)) for g in gt]
        ap_gt = coco.box_ap(gt_boxes, preds)
        out["stream_ap_gt"], out["stream_ap50_gt"] = ap_gt["ap"], ap_gt["ap50"]
        tm = mot.tracking_metrics(gt, tracks, ignored)
        out.update({k: tm[k] for k in ("mota", "idf1", "hota")})
        out["tracking"] = {k: v for k, v in tm.items() if k not in ("mota", "idf1", "hota")}
        out["tracking"]["idsw_per_100"] = 100.0 * float(tm["idsw"]) / max(len(frames), 1)
    return out
