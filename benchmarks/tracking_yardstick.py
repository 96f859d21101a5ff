"""heedful's tracker against a maintained ByteTrack, on the human-labelled clips (docs/tracking.md).

    python benchmarks/tracking_yardstick.py [--out docs]

YOLOX-Nano (heedful's default detector, its own score threshold 0.3) runs once on every frame of
each labelled clip (``pets09-walking.avi`` with PETS09-S2L1, ``tud-campus.mp4`` with TUD-Campus,
``../shared/data/gt/mot15``); every tracker then runs on those same detections of the people, one
update a frame, and its reported tracks of each frame are scored with TrackEval (CLEAR at IoU
0.5, Identity, HOTA; heedful.bench.mot) against the labels. No streaming clock: this is the
tracker alone (the benchmark's ``always`` and ``always-bytetrack`` policies add the clock).

Trackers: heedful's default (heedful.tracking.tracker), its velocity buffer, its appearance cue
and its re-finding of lost tracks taken out (an ablation: which rule buys what), its previous
rules, heedful's tracker with ByteTrack's stricter births, and ``supervision.ByteTrack``
(0.30.x) with the original ByteTrack's activation threshold 0.5 (the yardstick the benchmark runs
as ``always-bytetrack``; its births need 0.6), with 0.35 (births at 0.45, heedful's threshold) and
with supervision's default 0.25. Settings were chosen on ``pets09-walking`` (the development
split); ``tud-campus`` is held out.

Then the price of stricter births on the benchmark's own yardstick: the regression baseline's
slice (heedful.bench.baseline: two clips, its policies, box AP against the ``always`` detections)
replayed with heedful's default tracker and with ByteTrack's births (:data:`STRICT`), per class.
And the appearance cue's cost: :func:`heedful.tracking.appearance.signatures` timed on the labelled
boxes of the first clip. Writes ``<out>/tracking_yardstick.json`` and ``<out>/tracking_yardstick.md``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from heedful.bench import mot
from heedful.bench.trace import Trace, record_trace
from heedful.io.sources import open_source
from heedful.modules.registry import build_detector
from heedful.paths import data_root
from heedful.tracking import appearance
from heedful.tracking.bytetrack import ByteTrackTracker
from heedful.tracking.tracker import Tracker, TrackerParams

CLIPS = {"pets09-walking.avi": ("PETS09-S2L1", "dev"), "tud-campus.mp4": ("TUD-Campus", "held-out")}
TRACKERS: dict[str, Callable[[float], Tracker]] = {
    "heedful": lambda fps: Tracker(),
    "heedful, no velocity buffer": lambda fps: Tracker(TrackerParams(velocity_buffer=0.0)),
    "heedful, no appearance cue": lambda fps: Tracker(TrackerParams(appearance=False)),
    "heedful, no re-finding of lost tracks": lambda fps: Tracker(TrackerParams(lost_s=0.0)),
    "heedful's previous rules (one stage, neither)": lambda fps: Tracker(
        TrackerParams(appearance=False, lost_s=0.0, high_score=0.0, velocity_buffer=0.0)
    ),
    "heedful with ByteTrack's births (0.6, confirmed)": lambda fps: Tracker(TrackerParams(**STRICT)),
    "ByteTrack 0.5 (always-bytetrack)": lambda fps: ByteTrackTracker(fps),
    "ByteTrack 0.35 (births at 0.45, as heedful's)": lambda fps: ByteTrackTracker(
        fps, track_activation_threshold=0.35
    ),
    "ByteTrack 0.25 (supervision's default)": lambda fps: ByteTrackTracker(
        fps, track_activation_threshold=0.25
    ),
}
STRICT = {"high_score": 0.5, "new_track_score": 0.6, "confirm_score": 0.8, "low_match_iou": 0.5}
KEYS = ("mota", "idf1", "hota", "idsw", "fp", "fn", "tp")


def track(trace: Trace, images: list[np.ndarray], make: Callable[[float], Tracker]) -> list[mot.MotFrame]:
    """The tracker's reported person tracks on each frame, updated with every frame's detections
    (and the frame's image, for the appearance cue)."""
    fps = 1.0 / float(np.median(np.diff(trace.t)))
    tracker = make(fps)
    out = []
    for k in range(len(trace)):
        if k:
            tracker.predict(float(trace.t[k] - trace.t[k - 1]))
        d = trace.detections(k)
        tracker.update(d[np.flatnonzero(d.class_name == "person")], float(trace.t[k]), None, images[k])
        out.append(mot.MotFrame(tracker.ids.copy(), np.array(tracker.xyxy, np.float64).reshape(-1, 4)))
    return out


def score(seq: mot.MotSequence, frames: list[mot.MotFrame]) -> dict[str, float]:
    m = mot.tracking_metrics(seq.frames, frames, seq.ignored)
    out: dict[str, float] = {k: float(m[k]) for k in KEYS}
    out["idsw_per_100"] = 100.0 * out["idsw"] / len(frames)
    out["precision"] = out["tp"] / max(out["tp"] + out["fp"], 1.0)
    out["recall"] = out["tp"] / max(out["tp"] + out["fn"], 1.0)
    return out


def births_price(root: Path, cache: Path) -> dict[str, Any]:
    """Box AP per class of the regression baseline's policies, default tracker vs :data:`STRICT`."""
    from heedful.bench import baseline
    from heedful.bench.run import bench_trace
    from heedful.bench.trace_io import cached_trace
    from heedful.config import Config

    out: dict[str, Any] = {}
    for name, frames in baseline.CLIPS.items():
        clip = root / "clips" / name
        trace = cached_trace(cache, clip, baseline.DETECTOR, baseline.POSE, None, frames, None, False)
        per: dict[str, Any] = {}
        for label, params in (("default", TrackerParams()), ("ByteTrack's births", TrackerParams(**STRICT))):
            cfg = Config().replace(tracker=params)
            result, _ = bench_trace(
                trace, baseline.POLICIES, sweeps={}, costs=baseline.COSTS, charge_scheduler=False, base=cfg
            )
            per[label] = {p: m["stream_ap_by_class"] for p, m in result["policies"].items()}
        out[clip.stem] = per
    return out


def signature_us(root: Path, seq: mot.MotSequence, clip: str, frames: int = 100) -> float:
    """Median microseconds per box of :func:`appearance.signatures` on the labelled boxes."""
    per_box = []
    with open_source(str(root / "clips" / clip)) as source:
        for k, frame in enumerate(source):
            if k >= frames:
                break
            boxes = seq.frames[k].xyxy
            if len(boxes):
                t0 = time.perf_counter()
                appearance.signatures(frame.image, boxes)
                per_box.append((time.perf_counter() - t0) * 1e6 / len(boxes))
    return float(np.median(per_box))


def render(results: dict[str, Any]) -> str:
    rows = [
        "# Tracking yardstick: heedful's tracker and ByteTrack on the same detections",
        "",
        "Written by `python benchmarks/tracking_yardstick.py` (its docstring says what is run);",
        "the figures are in `tracking_yardstick.json`. YOLOX-Nano on every frame, person tracks",
        "scored with TrackEval against the human MOTChallenge labels. `pets09-walking` is the",
        "development split (the tracker's settings were chosen on it), `tud-campus` is held out.",
        "",
        "| clip (split) | tracker | MOTA | IDF1 | HOTA | ID switches (per 100 frames) | precision | recall |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for clip, c in results["clips"].items():
        for name, m in c["trackers"].items():
            rows.append(
                f"| {clip} ({c['split']}) | {name} | {m['mota']:.3f} | {m['idf1']:.3f} | {m['hota']:.3f} | "
                f"{m['idsw']:.0f} ({m['idsw_per_100']:.1f}) | {m['precision']:.3f} | {m['recall']:.3f} |"
            )
    rows += [
        "",
        f"Appearance signatures: {results['signature_us_per_box']:.0f} us a box (median over the first "
        "100 frames of the dev clip's labelled boxes, this machine).",
        "",
        "**The price of ByteTrack's births** on the benchmark's own yardstick (the regression baseline's",
        "slice: box AP per class against the `always` detections; default tracker -> ByteTrack's births):",
        "",
        "| clip | policy | box AP per class |",
        "|---|---|---|",
    ]
    for clip, per in results["births_price"].items():
        default, strict = per["default"], per["ByteTrack's births"]
        for policy, classes in default.items():
            cells = ", ".join(
                f"{c} {v:.2f} -> {strict[policy].get(c, float('nan')):.2f}"
                for c, v in sorted(classes.items())
            )
            rows.append(f"| {clip} | {policy} | {cells} |")
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs"))
    ap.add_argument("--cache", type=Path, default=None, help="trace cache (default: the bench's)")
    args = ap.parse_args()
    root = data_root()
    if root is None:
        raise SystemExit(
            "tracking_yardstick: ../shared/data not found (HEEDFUL_DATA or the shared folder beside the repo)"
        )
    warnings.filterwarnings("ignore", category=FutureWarning)  # supervision's ByteTrack notice
    results: dict[str, Any] = {"machine": {"python": platform.python_version()}, "clips": {}}
    for clip, (seq_name, split) in CLIPS.items():
        seq = mot.load_mot_sequence(root / "gt" / "mot15" / seq_name)
        trace = record_trace(str(root / "clips" / clip), build_detector("yolox"), None, progress=False)
        mot.check_length(seq, len(trace))
        with open_source(str(root / "clips" / clip)) as source:
            images = [frame.image for frame in source]
        c: dict[str, Any] = {"split": split, "labels": seq_name, "frames": len(trace), "trackers": {}}
        for name, make in TRACKERS.items():
            c["trackers"][name] = score(seq, track(trace, images, make))
            print(clip, name, {k: round(v, 3) for k, v in c["trackers"][name].items()}, flush=True)
        results["clips"][Path(clip).stem] = c
    first_clip, (first_seq, _) = next(iter(CLIPS.items()))
    results["signature_us_per_box"] = signature_us(
        root, mot.load_mot_sequence(root / "gt" / "mot15" / first_seq), first_clip
    )
    from heedful.bench.command import default_cache

    results["births_price"] = births_price(root, args.cache or default_cache())
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "tracking_yardstick.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "tracking_yardstick.md").write_text(render(results))


if __name__ == "__main__":
    main()
