"""Benchmark metrics of one simulated stream against the ``always`` trace (paper V; docs/benchmark.md).

:func:`evaluate` takes what :class:`~heedful.runtime.replay.StreamSimulator` returned for one policy,
the trace it ran on and the trace's :class:`~heedful.bench.needs.Needs`, and returns a JSON-ready
dict (undefined ratios, 0 / 0, are None):

- cost: ``latency_ms`` (the paper's: the loop time charged on every frame plus the inference time
  of every run started, over the number of frames), ``compute_ms_per_s`` (inference ms per second
  of video), ``compute_ms_per_s_by_module``, ``compute_ms_per_s_settled`` (after the first 3 s:
  what a budget is judged by), ``loop_ms_per_s`` (the loop time charged, per second),
  ``total_ms_per_s`` (the two together: the benchmark's compute axis), ``runs`` (per module, the
  frames on which a run of it started), ``hold_wait_ms_mean`` / ``hold_wait_ms_p95`` (how long
  each frame waited for its own runs, ``hold_s``: what the hold adds to its latency; 0 without);
- scheduling: ``activation_recall`` (needed frames the module was started on), ``keyframe_accuracy``
  (needed frames the policy wanted it on, free or not), ``activation_precision`` (started frames that
  needed it), and the same per person: ``person_activation_recall``, ``person_keyframe_accuracy``;
- freshness: ``staleness_ms_mean`` / ``staleness_ms_p95``, the age of the output in use;
- streaming accuracy against the ``always`` output of every frame: ``stream_box_iou``,
  ``stream_box_miss_rate``, ``stream_pose_oks``; with a reference relevant set (``relevant``, from
  :func:`relevant_references`) the box figures restricted to it, ``stream_box_iou_relevant`` and
  ``stream_box_miss_rate_relevant``, and ``stream_box_relevant_share``;
- counts: ``frames``, ``duration_s``, ``needs``, ``person_needs``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from heedful.bench.needs import Needs, PoseRows, pair_oks
from heedful.bench.trace import PERSON, Trace
from heedful.runtime.replay import SimFrame
from heedful.scene.trace_relevance import FrameRelevance
from heedful.types import box_iou

MODULES = ("detector", "pose")
PERSON_IOU = 0.5  # box IoU that makes a trace person and a policy's track the same person


def _ratio(num: float, den: float) -> float | None:
    return float(num) / float(den) if den else None


def _mean(values: Sequence[float] | np.ndarray) -> float | None:
    return float(np.mean(values)) if len(values) else None


def _p95(values: Sequence[float] | np.ndarray) -> float | None:
    return float(np.percentile(values, 95)) if len(values) else None


def match(iou: np.ndarray, min_iou: float) -> tuple[np.ndarray, np.ndarray]:
    """Hungarian assignment maximising the total IoU; pairs below ``min_iou`` are dropped."""
    if not iou.size:
        return np.zeros(0, int), np.zeros(0, int)
    weight = np.where(iou >= min_iou, iou, 0.0)
    rows, cols = linear_sum_assignment(weight, maximize=True)
    keep = iou[rows, cols] >= min_iou
    return rows[keep], cols[keep]


def _tracks(frame: SimFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The policy's tracks in use on ``frame``: boxes (n, 4), class names, track ids."""
    tracks = frame.record.tracks
    if not tracks:
        return np.zeros((0, 4)), np.zeros(0, dtype=object), np.zeros(0, int)
    xyxy = np.array([d["xyxy"] for d in tracks], dtype=np.float64).reshape(-1, 4)
    names = np.array([str(d["class"]) for d in tracks], dtype=object)
    return xyxy, names, np.array([int(d["id"]) for d in tracks], dtype=int)


def _duration(t: np.ndarray, trace: Trace) -> float:
    """Seconds of video the frames cover: first to last timestamp plus one (median) frame step."""
    steps = np.diff(t) if len(t) > 1 else np.diff(trace.t)
    return float(t[-1] - t[0] + (np.median(steps) if len(steps) else 0.0))


class _Reference:
    """The ``always`` outputs the streams are scored against, sliced per frame."""

    def __init__(self, trace: Trace, needs: Needs) -> None:
        self.trace = trace
        self.score_hi = needs.params.score_hi
        self.rows = PoseRows(trace, needs.params.conf_min) if trace.layout is not None else None
        self.names = trace.class_names

    def confident(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frame ``k``'s confident detections: boxes, class names and their rows in the trace."""
        t = self.trace
        s = slice(int(t.det_offsets[k]), int(t.det_offsets[k + 1]))
        keep = t.det_score[s] >= self.score_hi
        return t.det_xyxy[s][keep], self.names[t.det_class[s][keep]], np.arange(s.start, s.stop)[keep]

    def crops(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        t = self.trace
        s = slice(int(t.crop_offsets[k]), int(t.crop_offsets[k + 1]))
        return t.crop_xyxy[s], t.crop_track_id[s]


def relevant_references(
    trace: Trace, relevance: Sequence[FrameRelevance], min_iou: float = 0.5
) -> np.ndarray:
    """(N,) bool over the trace's detection rows: the detection is one of a relevant track.

    ``relevance`` is :func:`~heedful.scene.trace_relevance.relevance_over_trace` of the trace (one
    :class:`FrameRelevance` per frame, over the always-run tracks after that frame's update). Each
    frame's detections are matched one-to-one to its tracks of the same class (Hungarian on box IoU
    >= ``min_iou``: an observed track's box is its detection's, filtered); a detection takes its
    track's relevant flag, and one without a track (a detection too faint to start one) is not relevant.
    """
    if len(relevance) != len(trace):
        raise ValueError(f"relevance of {len(relevance)} frames for a trace of {len(trace)} frames")
    out = np.zeros(len(trace.det_score), dtype=bool)
    names = trace.class_names
    for k, fr in enumerate(relevance):
        s = slice(int(trace.det_offsets[k]), int(trace.det_offsets[k + 1]))
        tracks = trace.tracks(k)
        if s.stop == s.start or not len(tracks) or not fr.relevant.any():
            continue
        if len(fr.track_ids) != len(tracks) or not np.array_equal(fr.track_ids, tracks.track_id):
            raise ValueError(f"frame {k}: the relevance's track ids are not the trace's")
        same = names[trace.det_class[s]][:, None] == np.asarray(tracks.class_name, dtype=object)[None, :]
        iou = np.where(same, box_iou(trace.det_xyxy[s], tracks.xyxy), 0.0)
        r, c = match(iou, min_iou)
        out[s.start + r] = fr.relevant[c]
    return out


def _box_accuracy(
    frames: Sequence[SimFrame], ref: _Reference, iou_match: float, relevant: np.ndarray | None
) -> tuple[list[float], int, list[float], int]:
    """IoUs of the matched (reference detection, track in use) pairs and the reference count; then
    the same restricted to the relevant reference detections (the same matching, not a new one)."""
    ious: list[float] = []
    rel_ious: list[float] = []
    total = rel_total = 0
    for f in frames:
        gt, gt_names, rows = ref.confident(f.index)
        total += len(gt)
        is_rel = relevant[rows] if relevant is not None else np.zeros(len(rows), dtype=bool)
        rel_total += int(is_rel.sum())
        if not len(gt):
            continue
        xyxy, names, _ = _tracks(f)
        iou = np.where(gt_names[:, None] == names[None, :], box_iou(gt, xyxy), 0.0)
        r, c = match(iou, iou_match)
        ious.extend(iou[r, c].tolist())
        rel_ious.extend(iou[r, c][is_rel[r]].tolist())
    return ious, total, rel_ious, rel_total


def _pose_accuracy(frames: Sequence[SimFrame], ref: _Reference) -> list[float]:
    """OKS of every reference person (a trace crop with a pose) against the pose in use on its box;
    0 for a reference person with no pose in use there."""
    out: list[float] = []
    rows = ref.rows
    if rows is None:
        return out
    t = ref.trace
    for f in frames:
        people = rows.people(f.index)
        if not people:
            continue
        r = np.fromiter(people.values(), dtype=int, count=len(people))
        scores = np.zeros(len(r))
        poses = f.record.poses
        if poses is not None and len(poses):
            i, j = match(box_iou(t.crop_xyxy[r], poses.box), PERSON_IOU)
            if len(i):
                pred = np.where(poses.confidence[j][..., None] > 0, poses.xy[j], np.nan)
                gt = r[i]
                o = pair_oks(pred, t.pose_xy[gt], rows.visible[gt], rows.area[gt], rows.sigmas)
                scores[i] = np.nan_to_num(o, nan=0.0)
        out.extend(scores.tolist())
    return out


def _person_hits(
    frames: Sequence[SimFrame], ref: _Reference, person: dict[int, set[int]]
) -> tuple[int, int, int]:
    """``(pairs, activated, wanted)`` over the (person, frame) pairs that need a pose: a pair is
    activated (wanted) when the policy's track matched to the trace person by box IoU is among the
    pose module's targets started (chosen) on that frame."""
    pairs = activated = wanted = 0
    for f in frames:
        need = person.get(f.index)
        if not need:
            continue
        pairs += len(need)
        crop_xyxy, crop_ids = ref.crops(f.index)
        xyxy, names, ids = _tracks(f)
        people = names == PERSON
        r, c = match(box_iou(crop_xyxy, xyxy[people]), PERSON_IOU)
        policy_id = dict(zip(crop_ids[r].tolist(), ids[people][c].tolist()))
        started, chosen = set(f.pose_started), set(f.pose_wanted)
        for tid in need:
            pid = policy_id.get(tid)
            activated += pid is not None and pid in started
            wanted += pid is not None and pid in chosen
    return pairs, activated, wanted


def _staleness(frames: Sequence[SimFrame]) -> dict[str, list[float]]:
    det = [f.age_ms["detector"] for f in frames if "detector" in f.age_ms]
    pose = [float(np.mean(list(f.pose_age_ms.values()))) for f in frames if f.pose_age_ms]
    return {"detector": det, "pose": pose}


SETTLE_S = 3.0  # a budget is judged once settled: after the stream's first 3 s


def _settled_rate(t: np.ndarray, run: dict[str, np.ndarray], settle_s: float) -> float | None:
    """Module compute per second of video after the first ``settle_s`` seconds (None when the
    stream is not that long): what a budget is judged by."""
    late = t >= t[0] + settle_s
    if late.sum() < 2:
        return None
    span = float(t[late][-1] - t[late][0]) * len(t[late]) / max(len(t[late]) - 1, 1)
    return _ratio(float(sum(r[late].sum() for r in run.values())), span)


def evaluate(
    frames: Sequence[SimFrame],
    trace: Trace,
    needs: Needs,
    *,
    iou_match: float = 0.5,
    relevant: np.ndarray | None = None,
) -> dict[str, Any]:
    """Every metric of one policy's simulated stream ``frames`` over ``trace`` (module docstring).
    ``relevant``: the reference relevant set, (N,) bool over the trace's detection rows
    (:func:`relevant_references`); without it the ``*_relevant`` figures are None."""
    if not frames:
        raise ValueError("no frames to evaluate")
    if relevant is not None and len(relevant) != len(trace.det_score):
        raise ValueError(f"relevant has {len(relevant)} entries for {len(trace.det_score)} trace detections")
    idx = np.array([f.index for f in frames], dtype=int)
    if idx.min() < 0 or idx.max() >= len(trace):
        raise ValueError(f"frame indices {idx.min()}..{idx.max()} outside the trace's {len(trace)} frames")
    if len(needs.detector) != len(trace) or len(needs.pose) != len(trace):
        raise ValueError("the needs were computed on another trace (lengths differ)")
    n = len(frames)
    t = np.array([f.t for f in frames], dtype=np.float64)
    duration = _duration(t, trace)
    sched = np.array([f.loop_ms for f in frames], dtype=np.float64)  # the loop time the clock charged
    run = {m: np.array([f.run_ms.get(m, 0.0) for f in frames], dtype=np.float64) for m in MODULES}
    started = {m: np.array([m in f.started for f in frames]) for m in MODULES}
    wanted = {m: np.array([m in f.wanted for f in frames]) for m in MODULES}
    needed = {"detector": needs.detector[idx], "pose": needs.pose[idx]}
    compute = {m: float(run[m].sum()) for m in MODULES}
    waits = np.array([f.hold_ms for f in frames], dtype=np.float64)

    ref = _Reference(trace, needs)
    ious, n_ref_boxes, rel_ious, n_rel_boxes = _box_accuracy(frames, ref, iou_match, relevant)
    oks = _pose_accuracy(frames, ref)
    pairs, activated, chosen = _person_hits(frames, ref, needs.person)
    stale = _staleness(frames)
    return {
        "frames": n,
        "duration_s": duration,
        "latency_ms": float(sched.sum() + sum(compute.values())) / n,
        "hold_wait_ms_mean": float(np.mean(waits)),
        "hold_wait_ms_p95": float(np.percentile(waits, 95)),
        "compute_ms_per_s": _ratio(sum(compute.values()), duration),
        "compute_ms_per_s_by_module": {m: _ratio(compute[m], duration) for m in MODULES},
        "compute_ms_per_s_settled": _settled_rate(t, run, SETTLE_S),
        "loop_ms_per_s": _ratio(float(sched.sum()), duration),
        "total_ms_per_s": _ratio(sum(compute.values()) + float(sched.sum()), duration),
        "needs": {m: int(needed[m].sum()) for m in MODULES},
        "person_needs": pairs,
        "runs": {m: int(started[m].sum()) for m in MODULES},
        "activation_recall": {m: _ratio((needed[m] & started[m]).sum(), needed[m].sum()) for m in MODULES},
        "keyframe_accuracy": {m: _ratio((needed[m] & wanted[m]).sum(), needed[m].sum()) for m in MODULES},
        "activation_precision": {
            m: _ratio((needed[m] & started[m]).sum(), started[m].sum()) for m in MODULES
        },
        "person_activation_recall": _ratio(activated, pairs),
        "person_keyframe_accuracy": _ratio(chosen, pairs),
        "staleness_ms_mean": {m: _mean(stale[m]) for m in MODULES},
        "staleness_ms_p95": {m: _p95(stale[m]) for m in MODULES},
        "stream_box_iou": _mean(ious),
        "stream_box_miss_rate": _ratio(n_ref_boxes - len(ious), n_ref_boxes),
        "stream_box_iou_relevant": _mean(rel_ious),
        "stream_box_miss_rate_relevant": _ratio(n_rel_boxes - len(rel_ious), n_rel_boxes),
        "stream_box_relevant_share": _ratio(n_rel_boxes, n_ref_boxes) if relevant is not None else None,
        "stream_pose_oks": _mean(oks),
    }
