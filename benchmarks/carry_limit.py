"""How well a box can be carried through 1-3 frames on the dev clip, by each way of carrying it
(docs/tracking.md, "What the asynchronous loop's lag alone costs").

    python benchmarks/carry_limit.py [--out docs]

``heedful.track`` runs ``--policy always`` (YOLOX-Nano on every frame, the detector alone) over
``pets09-walking.avi`` (PETS09-S2L1, the development split); each frame's person boxes are matched
one to one to the human labels at IoU 0.5. Every box of a track present at frames t-2, t-1 and t is
then carried from frame t to t+1, t+2 and t+3, wherever the track's own box at that frame matches a
label, by each carrier below, and counted kept when the carried box still overlaps that label by
IoU 0.5 (the share kept, and the mean IoU):

- ``hold``: the box left where it was;
- ``constant velocity``: moved (and resized) at the rate of its last two boxes; ``... size held``:
  moved only;
- ``flow``: heedful's flow (tracking/flow.py, its defaults), frame by frame, shift and per-axis
  scale; ``flow, size held``: its shift only (a box the flow does not measure moves at its
  constant velocity);
- at one step only: ``template <part>``: the box's upper part (70 % of its width, 5-60 % of its
  height) or whole box found on the next frame by normalized cross-correlation
  (``cv2.matchTemplate``, searched 0.8 box widths and 0.4 heights around it, sub-pixel peak), and
  the flow's shift with a 21 px window, 80 points or a 0.5 px forward-backward check.

Writes ``<out>/carry_limit.json`` and ``<out>/carry_limit.md``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

import heedful
from heedful.bench import mot
from heedful.io.sources import open_source
from heedful.paths import data_root
from heedful.tracking.flow import FlowParams, box_flow
from heedful.types import box_iou, xywh_center_to_xyxy, xyxy_to_xywh_center

CLIP, LABELS = "pets09-walking.avi", "PETS09-S2L1"
ONE_STEP = {"flow, 21 px window": FlowParams(window=21), "flow, 80 points": FlowParams(max_points=80),
            "flow, 0.5 px round trip": FlowParams(fb_error=0.5)}  # fmt: skip
PARTS = {"template, upper part": (0.15, 0.85, 0.05, 0.6), "template, whole box": (0.0, 1.0, 0.0, 1.0)}


def matched_tracks(
    root: Path, seq: mot.MotSequence
) -> list[tuple[dict[int, np.ndarray], dict[int, np.ndarray]]]:
    """Per frame: each person track's box, and the label box it matches (IoU >= 0.5, one to one)."""
    out = []
    for k, result in enumerate(
        heedful.track(root / "clips" / CLIP, policy="always", modules="detector", keep_images=False)
    ):
        people = result.detections[result.detections.class_name == "person"]
        boxes = {int(i): b for i, b in zip(people.tracker_id, people.xyxy)}
        labels, gt = {}, seq.frames[k].xyxy
        if len(people) and len(gt):
            iou = box_iou(people.xyxy, gt)
            rows, cols = linear_sum_assignment(-iou)
            labels = {int(people.tracker_id[r]): gt[c] for r, c in zip(rows, cols) if iou[r, c] >= 0.5}
        out.append((boxes, labels))
    return out


def template_shift(
    prev: np.ndarray, image: np.ndarray, box: np.ndarray, part: tuple[float, ...]
) -> np.ndarray | None:
    x1, y1, x2, y2 = box
    w, h = x2 - x1, y2 - y1
    tx1, tx2 = int(x1 + part[0] * w), int(x1 + part[1] * w)
    ty1, ty2 = int(y1 + part[2] * h), int(y1 + part[3] * h)
    height, width = image.shape
    if tx1 < 0 or ty1 < 0 or tx2 > width or ty2 > height or tx2 - tx1 < 4 or ty2 - ty1 < 4:
        return None
    sx, sy = int(0.8 * w), int(0.4 * h)
    ax1, ay1, ax2, ay2 = max(tx1 - sx, 0), max(ty1 - sy, 0), min(tx2 + sx, width), min(ty2 + sy, height)
    score = cv2.matchTemplate(image[ay1:ay2, ax1:ax2], prev[ty1:ty2, tx1:tx2], cv2.TM_CCOEFF_NORMED)
    _, _, _, (lx, ly) = cv2.minMaxLoc(score)

    def peak(a: float, b: float, c: float) -> float:
        d = a - 2 * b + c
        return 0.0 if d == 0 else 0.5 * (a - c) / d

    ox = peak(*score[ly, lx - 1 : lx + 2]) if 0 < lx < score.shape[1] - 1 else 0.0
    oy = peak(*score[ly - 1 : ly + 2, lx]) if 0 < ly < score.shape[0] - 1 else 0.0
    return np.array([ax1 + lx + ox - tx1, ay1 + ly + oy - ty1])


def measure(root: Path) -> dict[str, Any]:
    seq = mot.load_mot_sequence(root / "gt" / "mot15" / LABELS)
    tracks = matched_tracks(root, seq)
    with open_source(str(root / "clips" / CLIP)) as source:
        frames = [(frame.t, cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)) for frame in source]
    kept: dict[int, dict[str, list[float]]] = {k: {} for k in (1, 2, 3)}

    def score(step: int, name: str, carried: dict[int, np.ndarray], labels: dict[int, np.ndarray]) -> None:
        for i, c in carried.items():
            kept[step].setdefault(name, []).append(
                float(box_iou(xywh_center_to_xyxy(c[None]), labels[i][None])[0, 0])
            )

    for t in range(2, len(tracks) - 3):
        now, before, earlier = tracks[t][0], tracks[t - 1][0], tracks[t - 2][0]
        ids = [i for i in now if i in before and i in earlier]
        if not ids:
            continue
        c0 = {i: xyxy_to_xywh_center(now[i][None])[0] for i in ids}
        rate = {i: c0[i] - xyxy_to_xywh_center(before[i][None])[0] for i in ids}
        flowed = {i: c0[i].copy() for i in ids}
        shifted = {i: c0[i].copy() for i in ids}
        for step in (1, 2, 3):
            (t_a, a), (t_b, b) = frames[t + step - 1], frames[t + step]
            m = box_flow(
                a, b, xywh_center_to_xyxy(np.array([flowed[i] for i in ids])), FlowParams(), t_b - t_a
            )
            m_shift = box_flow(
                a, b, xywh_center_to_xyxy(np.array([shifted[i] for i in ids])), FlowParams(), t_b - t_a
            )
            for n, i in enumerate(ids):
                if m.ok[n]:
                    flowed[i] = np.r_[flowed[i][:2] + m.shift[n], flowed[i][2:] * m.scale[n]]
                else:
                    flowed[i] = flowed[i] + rate[i]
                shifted[i] = np.r_[
                    shifted[i][:2] + (m_shift.shift[n] if m_shift.ok[n] else rate[i][:2]), shifted[i][2:]
                ]
            labels = tracks[t + step][1]
            on = [i for i in ids if i in labels]
            score(step, "hold", {i: c0[i] for i in on}, labels)
            score(step, "constant velocity", {i: c0[i] + step * rate[i] for i in on}, labels)
            score(
                step,
                "constant velocity, size held",
                {i: np.r_[c0[i][:2] + step * rate[i][:2], c0[i][2:]] for i in on},
                labels,
            )
            score(step, "flow", {i: flowed[i] for i in on}, labels)
            score(step, "flow, size held", {i: shifted[i] for i in on}, labels)
            if step == 1:
                (t_a, a), (t_b, b) = frames[t], frames[t + 1]
                for name, params in ONE_STEP.items():
                    m = box_flow(a, b, xywh_center_to_xyxy(np.array([c0[i] for i in ids])), params, t_b - t_a)
                    moved = {
                        i: np.r_[c0[i][:2] + (m.shift[n] if m.ok[n] else rate[i][:2]), c0[i][2:]]
                        for n, i in enumerate(ids)
                    }
                    score(1, f"{name}, size held", {i: moved[i] for i in on}, labels)
                for name, part in PARTS.items():
                    moved = {}
                    for i in on:
                        s = template_shift(a, b, now[i], part)
                        moved[i] = np.r_[c0[i][:2] + (s if s is not None else rate[i][:2]), c0[i][2:]]
                    score(1, name, moved, labels)
    return {
        str(step): {
            name: {"boxes": len(v), "kept": float(np.mean(np.array(v) >= 0.5)), "mean_iou": float(np.mean(v))}
            for name, v in by.items()
        }
        for step, by in kept.items()
    }


def render(results: dict[str, Any]) -> str:
    rows = [
        "# How well a box is carried through 1-3 frames (the dev clip's walkers)",
        "",
        "Written by `python benchmarks/carry_limit.py` (its docstring says what is run); figures in",
        "`carry_limit.json`. Each cell: the share of `always`'s label-matching boxes still matching",
        "their label (IoU 0.5) once carried that many frames, and their mean IoU.",
        "",
        "| carrier | 1 frame | 2 frames | 3 frames |",
        "|---|---|---|---|",
    ]
    for name in results["1"]:
        cells = []
        for step in ("1", "2", "3"):
            r = results[step].get(name)
            cells.append("-" if r is None else f"{r['kept']:.3f} ({r['mean_iou']:.3f})")
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    rows.append("")
    rows.append(f"Boxes a step: {', '.join(str(results[s]['hold']['boxes']) for s in ('1', '2', '3'))}.")
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs"))
    args = ap.parse_args()
    root = data_root()
    if root is None:
        raise SystemExit(
            "carry_limit: ../shared/data not found (HEEDFUL_DATA or the shared folder beside the repo)"
        )
    results = measure(root)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "carry_limit.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "carry_limit.md").write_text(render(results))


if __name__ == "__main__":
    main()
