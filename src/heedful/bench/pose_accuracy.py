"""Accuracy of the pose adapters against human keypoint labels (COCO OKS), and their crop times.

* :func:`evaluate_wholebody` runs a pose module on every labelled person's ground-truth box of a
  COCO-WholeBody file and scores it with OKS: for a COCO-WholeBody-133 module over the whole body
  (133 points, the 133 COCO-WholeBody sigmas) and per part (body, foot, face, left hand, right hand,
  each with its own sigmas and that part's visible labels); for a COCO-17 / MediaPipe-33 module
  over the 17 body labels only.
* :func:`evaluate_posetrack` does the body-17 OKS on PoseTrack18 labels. PoseTrack's 17 points
  are COCO's except 1 and 2 (``head_bottom`` and ``head_top`` instead of the eyes), so those two
  are left out (13 + nose + ears = 15 points scored), and as PoseTrack has no segment area the box
  area ``w * h`` stands in for it (more lenient than COCO's segment area).
* :func:`evaluate_reference_track` compares MediaPipe-33 output on a video with a stored
  BlazePose-full run (pixel error; a regression check, not human labels).

OKS is cocoapi's (see :func:`heedful.layouts.oks`); a ground-truth keypoint counts when its
visibility value is > 0, and a person / part with no visible label is left out of that mean. As in
cocoapi the predicted confidences play no part: a point the module did not produce (confidence 0)
is scored where the module put it (Holistic parks a missing hand on the pose wrist and a missing
face on the nose, so a missing hand still earns a little OKS). ``found_fraction`` says how often
each whole-body part was produced.
Crop times are per crop in ms, the first call of each module excluded as warm-up.

Run ``python -m heedful.bench.pose_accuracy --out docs/pose_accuracy.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from heedful.layouts import COCO17, COCO_WHOLEBODY133, MEDIAPIPE33_TO_COCO17, oks
from heedful.modules.base import PoseModule
from heedful.types import Frame

WHOLEBODY_PARTS: dict[str, tuple[int, int]] = {
    "body": (0, 17),
    "foot": (17, 23),
    "face": (23, 91),
    "left_hand": (91, 112),
    "right_hand": (112, 133),
}
_WB_FIELDS = ("keypoints", "foot_kpts", "face_kpts", "lefthand_kpts", "righthand_kpts")
POSETRACK_SCORED = (0, *range(3, 17))  # COCO-17 indices PoseTrack18 labels the same way


def _read_rgb(path: Path) -> np.ndarray:
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"cannot read image {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _find_image(images_dir: Path, file_name: str) -> Path:
    """``file_name`` under ``images_dir``, also as its base name or ``<folder>_<name>`` (PoseTrack)."""
    p = Path(file_name)
    for cand in (images_dir / p, images_dir / p.name, images_dir / f"{p.parent.name}_{p.name}"):
        if cand.is_file():
            return cand
    raise FileNotFoundError(f"image {file_name!r} not found under {images_dir}")


def _xywh_to_xyxy(b: list[float]) -> np.ndarray:
    x, y, w, h = (float(v) for v in b)
    return np.array([x, y, x + w, y + h])


def _body17(module: PoseModule, xy: np.ndarray, conf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """COCO-17 body points of a module's output (any of our layouts)."""
    if module.layout.name == "mediapipe33":
        idx = np.asarray(MEDIAPIPE33_TO_COCO17)
        return xy[idx], conf[idx]
    return xy[:17], conf[:17]


def _run_one(module: PoseModule, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    poses = module(Frame(0, 0.0, image), box.reshape(1, 4))
    return poses.xy[0], poses.confidence[0], float(module.last_crop_ms[0])


def _summary(per_person: list[dict[str, Any]], keys: list[str]) -> dict[str, Any]:
    means, counts = {}, {}
    for key in keys:
        vals = [p["oks"][key] for p in per_person if p["oks"].get(key) is not None]
        means[key] = float(np.mean(vals)) if vals else None
        counts[key] = len(vals)
    times = [p["crop_ms"] for p in per_person[1:]]  # the first crop is the warm-up
    return {
        "mean_oks": means,
        "num_people": counts,
        "crop_ms": {
            "mean": float(np.mean(times)) if times else None,
            "median": float(np.median(times)) if times else None,
            "n": len(times),
        },
    }


def _nan_to_none(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def evaluate_wholebody(
    module: PoseModule, gt_json_path: str | Path, images_dir: str | Path
) -> dict[str, Any]:
    """Mean and per-person OKS of ``module`` on the ground-truth boxes of a COCO-WholeBody file.

    A COCO-WholeBody-133 module is scored on ``wholebody`` and each part; any other layout on
    ``body`` (COCO-17) only. Returns ``{"backend", "layout", "mean_oks", "num_people", "crop_ms",
    "per_person"}``.
    """
    gt = json.loads(Path(gt_json_path).read_text())
    images = {im["id"]: im for im in gt["images"]}
    wholebody = module.layout.name == COCO_WHOLEBODY133.name
    keys = ["wholebody", *WHOLEBODY_PARTS] if wholebody else ["body"]
    sigmas = COCO_WHOLEBODY133.sigma_array
    cache: dict[int, np.ndarray] = {}
    per_person: list[dict[str, Any]] = []
    for ann in gt["annotations"]:
        kpts = np.concatenate([np.asarray(ann[f], dtype=np.float64).reshape(-1, 3) for f in _WB_FIELDS])
        if not np.any(kpts[:, 2] > 0 if wholebody else kpts[:17, 2] > 0):
            continue
        img_id = ann["image_id"]
        if img_id not in cache:
            cache[img_id] = _read_rgb(_find_image(Path(images_dir), images[img_id]["file_name"]))
        box = _xywh_to_xyxy(ann["bbox"])
        xy, conf, ms = _run_one(module, cache[img_id], box)
        area = float(ann["area"])
        scores: dict[str, float | None] = {}
        if wholebody:
            scores["wholebody"] = _nan_to_none(oks(xy, kpts[:, :2], kpts[:, 2], area, sigmas))
            for part, (a, b) in WHOLEBODY_PARTS.items():
                s = oks(xy[a:b], kpts[a:b, :2], kpts[a:b, 2], area, sigmas[a:b])
                scores[part] = _nan_to_none(s)
        else:
            bxy, _ = _body17(module, xy, conf)
            scores["body"] = _nan_to_none(oks(bxy, kpts[:17, :2], kpts[:17, 2], area, COCO17))
        entry: dict[str, Any] = {"image": images[img_id]["file_name"], "annotation_id": ann["id"]}
        entry.update({"oks": scores, "crop_ms": ms})
        if wholebody:
            entry["found"] = {p: bool(np.any(conf[a:b] > 0)) for p, (a, b) in WHOLEBODY_PARTS.items()}
        per_person.append(entry)
    found = {}
    if wholebody and per_person:
        found = {
            "found_fraction": {
                p: float(np.mean([e["found"][p] for e in per_person])) for p in WHOLEBODY_PARTS
            }
        }
    return {
        "backend": module.backend,
        "layout": module.layout.name,
        **_summary(per_person, keys),
        **found,
        "per_person": per_person,
    }


def evaluate_posetrack(
    module: PoseModule, gt_json_path: str | Path, images_dir: str | Path
) -> dict[str, Any]:
    """Body OKS of ``module`` on PoseTrack18 labels (15 COCO-compatible points, area = box w*h)."""
    gt = json.loads(Path(gt_json_path).read_text())
    images = {im["id"]: im for im in gt["images"]}
    idx = np.asarray(POSETRACK_SCORED)
    cache: dict[int, np.ndarray] = {}
    per_person: list[dict[str, Any]] = []
    for ann in gt["annotations"]:
        kpts = np.asarray(ann["keypoints"], dtype=np.float64).reshape(17, 3)[idx]
        x, y, w, h = (float(v) for v in ann["bbox"])
        if not np.any(kpts[:, 2] > 0) or w <= 1 or h <= 1:
            continue
        img_id = ann["image_id"]
        if img_id not in cache:
            cache[img_id] = _read_rgb(_find_image(Path(images_dir), images[img_id]["file_name"]))
        xy, conf, ms = _run_one(module, cache[img_id], _xywh_to_xyxy(ann["bbox"]))
        bxy, _ = _body17(module, xy, conf)
        s = oks(bxy[idx], kpts[:, :2], kpts[:, 2], w * h, COCO17.sigma_array[idx])
        per_person.append(
            {
                "image": images[img_id]["file_name"],
                "annotation_id": ann["id"],
                "track_id": ann.get("track_id", -1),
                "oks": {"body": _nan_to_none(s)},
                "crop_ms": ms,
            }
        )
    return {
        "backend": module.backend,
        "layout": module.layout.name,
        **_summary(per_person, ["body"]),
        "per_person": per_person,
    }


def evaluate_reference_track(
    module: PoseModule, reference_json: str | Path, video: str | Path
) -> dict[str, Any]:
    """Pixel error of a MediaPipe-33 module against stored per-frame BlazePose keypoints of a video.

    The reference is ``[frame][33][x, y, z]`` in pixels; the module runs on the full frame box.
    """
    import cv2

    if module.layout.name != "mediapipe33":
        raise ValueError(f"evaluate_reference_track needs a mediapipe33 module, got {module.layout.name!r}")
    ref = np.asarray(json.loads(Path(reference_json).read_text()), dtype=np.float64)[..., :2]
    cap = cv2.VideoCapture(str(video))
    errors, times = [], []
    try:
        for i in range(len(ref)):
            ok, bgr = cap.read()
            if not ok:
                break
            image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            h, w = image.shape[:2]
            xy, _, ms = _run_one(module, image, np.array([0.0, 0.0, w, h]))
            errors.append(np.linalg.norm(xy - ref[i], axis=1))
            times.append(ms)
    finally:
        cap.release()
    err = np.asarray(errors)
    return {
        "backend": module.backend,
        "frames": len(err),
        "median_px": float(np.median(err)),
        "mean_px": float(np.mean(err)),
        "p90_px": float(np.percentile(err, 90)),
        "crop_ms": {"mean": float(np.mean(times[1:])), "median": float(np.median(times[1:]))},
    }


PART_NAMES = ("body", "face", "left_hand", "right_hand")
FOUND_CLIPS = (  # under the shared data folder
    "clips/bottles-hand.mp4",
    "clips/one-by-one-person.mp4",
    "clips/seated-webcam.mp4",
    "clips/carphone-seated.mp4",
    "gt/tfjs_pose_squats/pose_squats.mp4",  # one person, hands in view and large
)


def found_on_clips(
    modules: dict[str, PoseModule], data_root: Path, every: int = 10, frames: int = 600
) -> dict[str, Any]:
    """Where there are no labels: how often each whole-body module (one with ``last_parts``)
    produced each part, on every ``every``-th of a clip's first ``frames`` frames, run on the
    largest person box YOLOX-Nano finds there (the same box for every module), and its crop time."""
    from heedful.io.sources import open_source
    from heedful.modules.registry import build_detector

    detector = build_detector("auto", data_root / "models")
    out: dict[str, Any] = {}
    for clip in FOUND_CLIPS:
        path = data_root / clip
        if not path.is_file():
            continue
        found: dict[str, list[list[bool]]] = {name: [] for name in modules}
        times: dict[str, list[float]] = {name: [] for name in modules}
        with open_source(path) as source:
            for i, frame in enumerate(source):
                if i >= frames:
                    break
                if i % every:
                    continue
                dets = detector(frame)
                people = dets.xyxy[dets.class_name == "person"]
                if not len(people):
                    continue
                area = (people[:, 2] - people[:, 0]) * (people[:, 3] - people[:, 1])
                box = people[int(np.argmax(area))][None]
                for name, module in modules.items():
                    module(frame, box)
                    found[name].append([bool(getattr(module, "last_parts", {}).get(p)) for p in PART_NAMES])
                    times[name].append(float(module.last_crop_ms[0]))
        out[Path(clip).name] = {
            name: {
                "crops": len(found[name]),
                "found_fraction": dict(zip(PART_NAMES, np.mean(found[name], axis=0).tolist()))
                if found[name]
                else {},
                "crop_ms_median": float(np.median(times[name][1:] or times[name])) if times[name] else None,
            }
            for name in modules
        }
    return out


def run_all(data_root: Path) -> dict[str, Any]:
    """Every evaluation on the shared data folder: holistic, parts (Pose + Hands + Face Mesh on
    their own crops) and pose on COCO-WholeBody and PoseTrack18, and the whole-body modules' parts
    found on the shared clips."""
    from heedful.modules.mediapipe_holistic import MediaPipeWholeBody
    from heedful.modules.mediapipe_parts import MediaPipeParts
    from heedful.modules.mediapipe_pose import MediaPipePose

    wb = data_root / "gt" / "coco_wholebody"
    pt = data_root / "gt" / "posetrack18"
    sq = data_root / "gt" / "tfjs_pose_squats"
    holistic, parts, pose = MediaPipeWholeBody(), MediaPipeParts(), MediaPipePose()
    out: dict[str, Any] = {
        "coco_wholebody": {
            "holistic": evaluate_wholebody(holistic, wb / "test_coco_wholebody.json", wb),
            "parts": evaluate_wholebody(parts, wb / "test_coco_wholebody.json", wb),
            "pose": evaluate_wholebody(pose, wb / "test_coco_wholebody.json", wb),
        },
        "posetrack18": {
            "holistic": evaluate_posetrack(holistic, pt / "test_posetrack18_val.json", pt / "images"),
            "pose": evaluate_posetrack(pose, pt / "test_posetrack18_val.json", pt / "images"),
        },
    }
    out["found_on_clips"] = found_on_clips({"holistic": holistic, "parts": parts}, data_root)
    if (sq / "pose_squats.full.json").is_file():
        ref = MediaPipePose(layout="mediapipe33")
        out["tfjs_pose_squats"] = evaluate_reference_track(
            ref, sq / "pose_squats.full.json", sq / "pose_squats.mp4"
        )
    return out


def main(argv: list[str] | None = None) -> int:
    from heedful.paths import data_root

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/pose_accuracy.json"))
    parser.add_argument("--data", type=Path, default=None, help="shared data folder (default: found)")
    args = parser.parse_args(argv)
    root = args.data or data_root()
    if root is None:
        parser.error("shared data folder not found: pass --data or set HEEDFUL_DATA")
    result = run_all(Path(root))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    for name, section in result.items():
        for backend, res in section.items() if name in ("coco_wholebody", "posetrack18") else []:
            print(name, backend, {k: v and round(v, 3) for k, v in res["mean_oks"].items()}, res["crop_ms"])
    for clip, by_module in result.get("found_on_clips", {}).items():
        for backend, res in by_module.items():
            found = {k: round(v, 2) for k, v in res["found_fraction"].items()}
            print("found", clip, backend, res["crops"], found, res["crop_ms_median"])
    if "tfjs_pose_squats" in result:
        print("tfjs_pose_squats", {k: v for k, v in result["tfjs_pose_squats"].items() if k != "crop_ms"})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
