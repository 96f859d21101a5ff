"""Streaming outputs others can score: what a policy held at each frame, in the field's formats.

Per policy, under ``OUT/streams/<clip>/<policy>/``:

- ``tracks.txt``: MOTChallenge results text (``frame, id, left, top, width, height, conf, -1, -1,
  -1``; frame ``i`` of the video is line frame ``i + 1``) of the person tracks in use, scored by
  their track score: score it with TrackEval or motmetrics against ``gt/gt.txt``;
- ``detections.json``: COCO results JSON (``image_id`` = frame index + 1, ``category_id``,
  ``bbox`` xywh, ``score``) of every track in use, with ``categories.json`` naming the ids (the
  trace's class vocabulary, in its order, from 1);
- ``keypoints.json``: COCO keypoint results JSON of the poses in use (``[x, y, v] * K``, ``v`` 0
  for a keypoint the pose does not have), with the layout's name in ``categories.json``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from heedful.bench import coco, mot
from heedful.bench.scoring import person_tracks, policy_poses, track_boxes
from heedful.bench.trace import Trace
from heedful.io.sinks import write_json_atomic
from heedful.runtime.replay import SimFrame


def write_streams(folder: Path, frames: Sequence[SimFrame], trace: Trace) -> Path:
    """Write one policy's streaming outputs (module docstring) into ``folder``; returns it."""
    folder.mkdir(parents=True, exist_ok=True)
    people = [person_tracks(f) for f in frames]
    mot.write_mot_txt(folder / "tracks.txt", [p[0] for p in people], [p[1] for p in people])
    ids = {str(name): i + 1 for i, name in enumerate(trace.meta["class_names"])}
    write_json_atomic(folder / "detections.json", coco.coco_results([track_boxes(f) for f in frames], ids))
    categories = {"categories": [{"id": i, "name": n} for n, i in ids.items()]}
    layout = trace.layout
    if layout is not None:
        poses = [policy_poses(f, layout.num_keypoints) for f in frames]
        write_json_atomic(folder / "keypoints.json", coco.coco_keypoint_results(poses, ids.get("person", 1)))
        categories["keypoints"] = {"layout": layout.name, "names": list(layout.names)}  # type: ignore[assignment]
    write_json_atomic(folder / "categories.json", categories)
    return folder
