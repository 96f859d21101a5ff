"""The whole body as three scheduled parts against the whole-body module (docs/parts_schedule.md)

    python benchmarks/parts_schedule.py [--frames 300] [--out docs]

Issue 18's scheduling targets, each module set scored against its own every-frame output (so that
neither is judged by the other's model):

- keypoint AP (COCO-WholeBody-133 sigmas, OKS over every labelled-by-reference point) of
  ``detector,body,hands,face`` scheduled by heedful against ``detector,body,hands,face`` run on
  every frame, beside ``detector,pose`` (Holistic) scheduled by heedful against Holistic on every
  frame; and the pose compute each spent (ms of device time per second of video);
- each part's refresh rate (runs per second) beside its measured motion (the median speed of its
  keypoints in the every-frame run, in person heights per second).

Synchronous (``Pipeline.step``: each result fused on its own frame) with fixed module costs (the
modules' priors: the schedule does not follow this host's load), on the shared clips with people
and the squat video. A reference keypoint counts where its confidence is above 0.3; a prediction's
keypoints are those it carries (confidence above 0).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from heedful.bench.coco import PoseFrame, keypoint_ap
from heedful.config import Config
from heedful.io.sources import open_source
from heedful.layouts import COCO_WHOLEBODY133
from heedful.modules.registry import build_detector, build_pose
from heedful.paths import data_root
from heedful.pipeline import FrameRecord, Pipeline
from heedful.policy import HeedfulPolicy
from heedful.stages.parts import build_part_stages

CLIPS = (
    "clips/one-by-one-person.mp4",
    "clips/seated-webcam.mp4",
    "clips/carphone-seated.mp4",
    "clips/bottles-hand.mp4",
    "gt/tfjs_pose_squats/pose_squats.mp4",
)
PART_RANGES = {"body": (0, 23), "face": (23, 91), "hands": (91, 133)}
REF_CONF = 0.3
TARGET_COMPUTE = 0.7


def _fixed(module: Any) -> Any:
    module.cost.fixed = True  # the prior, every run: a repeatable schedule
    return module


def _pipeline(models: Path, split: bool, policy: str) -> Pipeline:
    from heedful.bench.policies import AlwaysPolicy

    detector = _fixed(build_detector("auto", models))
    chosen = AlwaysPolicy() if policy == "always" else HeedfulPolicy()
    if split:
        stages = build_part_stages(["body", "hands", "face"])
        for stage in stages:
            _fixed(stage.module)
        return Pipeline(detector, None, Config(), policy=chosen, stages=stages)
    return Pipeline(detector, _fixed(build_pose("wholebody")), Config(), policy=chosen)


def _run(
    path: Path, models: Path, split: bool, policy: str, frames: int
) -> tuple[list[FrameRecord], Pipeline]:
    pipe = _pipeline(models, split, policy)
    records = []
    with open_source(path) as source:
        for i, frame in enumerate(source):
            if i >= frames:
                break
            records.append(pipe.step(frame))
    return records, pipe


def _poses(records: list[FrameRecord], reference: bool) -> list[PoseFrame]:
    out = []
    for r in records:
        p = r.poses
        if p is None or not len(p):
            out.append(
                PoseFrame(np.zeros((0, 133, 2)), np.zeros((0, 133), bool), np.zeros((0, 4)), np.zeros(0))
            )
            continue
        visible = p.confidence > (REF_CONF if reference else 0.0)
        keep = visible.any(axis=1)
        box = np.asarray(p.box, np.float64)[keep]
        box[:, 2:] = np.maximum(box[:, 2:], box[:, :2] + 1.0)
        score = None if reference else p.confidence[keep].mean(axis=1)
        out.append(PoseFrame(np.asarray(p.xy, np.float64)[keep], visible[keep], box, score))
    return out


def _ap(reference: list[PoseFrame], predicted: list[PoseFrame], part: str | None = None) -> float | None:
    sig = COCO_WHOLEBODY133.sigma_array
    idx = None if part is None else np.arange(*PART_RANGES[part])
    return keypoint_ap(reference, predicted, sig, idx)["ap"]


def _charged_ms(records: list[FrameRecord], names: list[str]) -> float:
    """Pose compute charged: each run's fixed cost per person it ran on."""
    total = 0.0
    for r in records:
        for name in names:
            if name in r.ran:
                d = r.decisions[name]
                total += float(d.cost_ms)
    return total


def _motion(records: list[FrameRecord]) -> dict[str, float | None]:
    """Median speed of each part's keypoints (reference-visible on both frames), person heights/s."""
    speeds: dict[str, list[float]] = {k: [] for k in PART_RANGES}
    for a, b in zip(records, records[1:]):
        if a.poses is None or b.poses is None or not len(a.poses) or not len(b.poses):
            continue
        ids_a = a.poses.track_id.tolist()
        for j, tid in enumerate(b.poses.track_id.tolist()):
            if tid not in ids_a:
                continue
            i = ids_a.index(tid)
            height = max(float(b.poses.box[j, 3] - b.poses.box[j, 1]), 1.0)
            dt = max(b.t - a.t, 1e-6)
            for part, (lo, hi) in PART_RANGES.items():
                ok = (a.poses.confidence[i, lo:hi] > REF_CONF) & (b.poses.confidence[j, lo:hi] > REF_CONF)
                if ok.any():
                    d = np.linalg.norm(b.poses.xy[j, lo:hi][ok] - a.poses.xy[i, lo:hi][ok], axis=1)
                    speeds[part].append(float(np.median(d)) / height / dt)
    return {k: (float(np.median(v)) if v else None) for k, v in speeds.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)  # docs/parts_schedule.md is measured on 300
    ap.add_argument("--out", type=Path, default=Path("docs"))
    args = ap.parse_args()
    root = data_root()
    if root is None:
        raise SystemExit("shared data folder not found: set HEEDFUL_DATA")
    report: dict[str, Any] = {"frames": args.frames, "clips": {}}
    for clip in CLIPS:
        path = root / clip
        if not path.is_file():
            continue
        out: dict[str, Any] = {}
        runs = {}
        for split in (False, True):
            for policy in ("always", "heedful"):
                runs[(split, policy)] = _run(path, root / "models", split, policy, args.frames)
        seconds = max(runs[(False, "always")][0][-1].t - runs[(False, "always")][0][0].t, 1e-6)
        for split, label, names in (
            (False, "wholebody", ["pose"]),
            (True, "parts", ["body", "hands", "face"]),
        ):
            ref_records, _ = runs[(split, "always")]
            records, _ = runs[(split, "heedful")]
            ref, pred = _poses(ref_records, True), _poses(records, False)
            entry = {
                "ap": _ap(ref, pred),
                "ap_by_part": {part: _ap(ref, pred, part) for part in PART_RANGES},
                "pose_ms_per_s": _charged_ms(records, names) / seconds,
                "runs_per_s": {n: sum(n in r.ran for r in records) / seconds for n in names},
            }
            if split:
                entry["motion_heights_per_s"] = _motion(ref_records)
            out[label] = entry
        w, p = out["wholebody"], out["parts"]
        out["compute_ratio"] = p["pose_ms_per_s"] / w["pose_ms_per_s"] if w["pose_ms_per_s"] else None
        report["clips"][Path(clip).name] = out
        print(Path(clip).name, json.dumps(out), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "parts_schedule.json").write_text(json.dumps(report, indent=1) + "\n")
    lines = [
        "# The whole body as three scheduled parts, against the whole-body module",
        "",
        f"`python benchmarks/parts_schedule.py`: the first {args.frames} frames of each clip, synchronous,",
        "fixed module costs (their priors); each module set scored against its own every-frame run",
        "(keypoint AP with the COCO-WholeBody sigmas); pose compute in ms of device time per second.",
        f"Target (issue 18): the parts' AP at least the whole body's, at no more than {TARGET_COMPUTE:g}x its compute.",
        "",
        "| clip | whole-body AP | parts AP | whole-body ms/s | parts ms/s | ratio | body / hands / face runs per s | body / hands / face motion (heights/s) |",
        "|---|---:|---:|---:|---:|---:|---|---|",
    ]

    def f(x: float | None, d: int = 3) -> str:
        return "-" if x is None else f"{x:.{d}f}"

    for clip, out in report["clips"].items():
        w, p = out["wholebody"], out["parts"]
        rates = " / ".join(f(p["runs_per_s"][n], 1) for n in ("body", "hands", "face"))
        motion = " / ".join(f(p["motion_heights_per_s"][n], 3) for n in ("body", "hands", "face"))
        lines.append(
            f"| {clip} | {f(w['ap'])} | {f(p['ap'])} | {f(w['pose_ms_per_s'], 0)} | {f(p['pose_ms_per_s'], 0)} | "
            f"{f(out['compute_ratio'], 2)} | {rates} | {motion} |"
        )
    (args.out / "parts_schedule.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
