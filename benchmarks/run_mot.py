"""`heedful run` on the human-labelled clips, scored as MOTChallenge scores a tracker (docs/tracking.md).

    python benchmarks/run_mot.py [--policies always,heedful] [--hold-ms 0,40] [--out docs]

What a user gets from ``heedful run FILE`` (here :func:`heedful.track`, the same loop): each policy
runs the default modules (YOLOX-Nano and MediaPipe Holistic) over every frame of
``pets09-walking.avi`` (PETS09-S2L1) and ``tud-campus.mp4`` (TUD-Campus) with a fixed cost profile
(21 ms a detector run, 76 ms a pose crop: the decisions do not depend on this machine's speed),
and the person tracks of each frame's result are scored with TrackEval (heedful.bench.mot)
against the labels: MOTA, IDF1, HOTA, ID switches, and the share of frames the detector ran on.
``pets09-walking`` is the development split, ``tud-campus`` held out. With the costs fixed, a
file read as fast as possible is paced by its own clock (docs/streaming.md): each result lands on
the frame its cost says, so every run of a policy gives the same figures on any machine. Writes
``<out>/run_mot.json`` and ``<out>/run_mot.md``. ``--hold-ms``: each policy also with each frame
held that long for the runs it started (``heedful run --hold-ms``; a row "POLICY hold H ms"; the
synchronous ``always`` waits for every run anyway and is run once; ``frame``: held up to a frame
period for the runs expected to land within it, a row "POLICY hold a frame"). ``interval-1`` is the
detector on every frame in the asynchronous loop, each result used from the frame after its own
(carried one frame by the flow): what the loop's lag alone costs, whatever the schedule; held, it
is ``always`` (measured: the same figures), so it is run without a hold only.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

import heedful
from heedful.bench import mot
from heedful.paths import data_root
from heedful.timebase import HOLD_FRAME

CLIPS = {"pets09-walking.avi": ("PETS09-S2L1", "dev"), "tud-campus.mp4": ("TUD-Campus", "held-out")}
COSTS = {"detector": 21.0, "pose": 76.0}
KEYS = ("mota", "idf1", "hota", "idsw", "fp", "fn")


def run_clip(clip: Path, seq: mot.MotSequence, policy: str, hold_ms: float = 0.0) -> dict[str, Any]:
    frames, ran = [], 0
    for result in heedful.track(clip, policy=policy, costs=COSTS, keep_images=False, hold_s=hold_ms / 1000.0):
        people = result.detections[result.detections.class_name == "person"]
        frames.append(mot.MotFrame(people.tracker_id.astype(np.int64), people.xyxy.astype(np.float64)))
        ran += bool(result.decisions["detector"].run)
    mot.check_length(seq, len(frames))
    m = mot.tracking_metrics(seq.frames, frames, seq.ignored)
    out: dict[str, Any] = {k: float(m[k]) for k in KEYS}
    out["detector_frames"] = ran
    out["frames"] = len(frames)
    return out


def render(results: dict[str, Any]) -> str:
    rows = [
        "# `heedful run` on the labelled clips, scored against the human labels",
        "",
        "Written by `python benchmarks/run_mot.py` (its docstring says what is run); figures in `run_mot.json`.",
        "",
        "| clip (split) | policy | detector frames | MOTA | IDF1 | HOTA | ID switches |",
        "|---|---|---|---|---|---|---|",
    ]
    for clip, c in results["clips"].items():
        for policy, m in c["policies"].items():
            rows.append(
                f"| {clip} ({c['split']}) | {policy} | {m['detector_frames']} / {m['frames']} | {m['mota']:.3f} | "
                f"{m['idf1']:.3f} | {m['hota']:.3f} | {m['idsw']:.0f} |"
            )
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", default="always,heedful")
    ap.add_argument("--out", type=Path, default=Path("docs"))
    ap.add_argument(
        "--hold-ms", default="0", help="comma-separated holds in ms, or 'frame' (default 0: none)"
    )
    args = ap.parse_args()
    holds = [float("inf") if h == HOLD_FRAME else float(h) for h in args.hold_ms.split(",")]
    root = data_root()
    if root is None:
        raise SystemExit(
            "run_mot: ../shared/data not found (HEEDFUL_DATA or the shared folder beside the repo)"
        )
    results: dict[str, Any] = {"costs_ms": COSTS, "clips": {}}
    for clip, (seq_name, split) in CLIPS.items():
        seq = mot.load_mot_sequence(root / "gt" / "mot15" / seq_name)
        c: dict[str, Any] = {"split": split, "labels": seq_name, "policies": {}}
        for policy in args.policies.split(","):
            for hold in holds if policy not in ("always", "interval-1") else [0.0]:
                name = (
                    policy
                    if hold == 0
                    else f"{policy} hold {hold:g} ms"
                    if hold < float("inf")
                    else f"{policy} hold a frame"
                )
                c["policies"][name] = run_clip(root / "clips" / clip, seq, policy, hold)
                print(clip, name, c["policies"][name], flush=True)
        results["clips"][Path(clip).stem] = c
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "run_mot.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "run_mot.md").write_text(render(results))


if __name__ == "__main__":
    main()
