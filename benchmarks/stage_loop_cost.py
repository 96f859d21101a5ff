"""The loop's own cost with four scheduled modules against two (docs/stage_loop_cost.md)

    python benchmarks/stage_loop_cost.py [--frames 300] [--warmup 20] [--repeats 3] [--out docs]

Issue 18's target: with 4 modules and 10 people, the per-frame loop cost stays within 1.5x of the
two-module loop's. A 640x480 synthetic scene with 10 slowly drifting people and two ArUco markers;
heedful's default policy; the truth modules for the detector and pose (their inference is
excluded: ``FrameRecord.scheduler_ms`` is the step less the time inside module calls). Four
modules: the detector, pose, and two declared stages of the worked example (``examples/aruco``:
its 4x4 markers as ``aruco`` and the same reader as ``aruco2``), each with its own tracker, value
and record outputs. The two cases run in turn, ``repeats`` times, the best (lowest mean) of each
kept; the ratio is of one run's figures. Also clocked by the loop thread's CPU time (insensitive to
other processes).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from heedful.config import Config
from heedful.pipeline import Pipeline
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.types import Frame

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples" / "aruco"))
from heedful_aruco import ArucoStage  # noqa: E402

TARGET_RATIO = 1.5
PEOPLE = 10


class SecondAruco(ArucoStage):
    """A second declared stage (the same reader under another name)."""

    name = "aruco2"


def _scene() -> SyntheticScene:
    rng = np.random.default_rng(0)
    actors = []
    for i in range(PEOPLE):
        col, row = i % 5, i // 5
        velocity = (float(rng.uniform(4.0, 8.0)), 0.0)
        actors.append(Actor("person", (col * 128 + 20.0, row * 200 + 30.0), (44.0, 120.0), velocity))
    return SyntheticScene(640, 480, 30.0, actors)


def _markers(image: np.ndarray) -> np.ndarray:
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    out = image.copy()
    for mid, (x, y) in ((7, (20, 420)), (3, (560, 420))):
        out[y - 8 : y + 48, x - 8 : x + 48] = 255
        out[y : y + 40, x : x + 40] = cv2.aruco.generateImageMarker(dictionary, mid, 40)[..., None]
    return out


def _case(stages: int, images: list[np.ndarray], warmup: int, clock: str) -> np.ndarray:
    scene = _scene()
    declared = [ArucoStage(), SecondAruco()][: max(stages - 2, 0)]
    kwargs = {"clock": time.thread_time} if clock == "cpu" else {}
    pipe = Pipeline(TruthDetector(scene), TruthPose(scene), Config(), stages=declared, **kwargs)  # type: ignore[arg-type]
    out = []
    for i, image in enumerate(images):
        record = pipe.step(Frame(i, i / scene.fps, image, "synthetic"))
        if i >= warmup:
            out.append(record.scheduler_ms)
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("docs"))
    args = ap.parse_args()
    scene = _scene()
    images = [_markers(scene.render(i / scene.fps)) for i in range(args.warmup + args.frames)]
    best: dict[tuple[int, str], np.ndarray] = {}
    for _ in range(args.repeats):
        for clock in ("wall", "cpu"):
            for stages in (2, 4):
                ms = _case(stages, images, args.warmup, clock)
                if (stages, clock) not in best or ms.mean() < best[(stages, clock)].mean():
                    best[(stages, clock)] = ms
    cases = {
        f"{stages} modules, {clock}": {
            "mean_ms": float(ms.mean()),
            "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)),
        }
        for (stages, clock), ms in sorted(best.items())
    }
    ratio = {clock: best[(4, clock)].mean() / best[(2, clock)].mean() for clock in ("wall", "cpu")}
    report = {
        "people": PEOPLE,
        "frames": args.frames,
        "repeats": args.repeats,
        "cases": cases,
        "ratio_4_to_2": ratio,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "stage_loop_cost.json").write_text(json.dumps(report, indent=1) + "\n")
    lines = [
        "# Loop cost with four scheduled modules against two",
        "",
        f"`python benchmarks/stage_loop_cost.py`: {PEOPLE} people, two ArUco markers, heedful's default,",
        f"{args.frames} frames after {args.warmup} warm-up, best of {args.repeats} runs per case; the",
        "detector and pose are truth modules and every module call's time is excluded",
        "(`FrameRecord.scheduler_ms`). Four modules: the detector, pose and two declared stages of",
        "`examples/aruco` (each with its own tracker, value and outputs).",
        f"Target (issue 18): four within {TARGET_RATIO:g}x of two.",
        "",
        "| modules | clock | mean ms | p50 ms | p99 ms |",
        "|---|---|---:|---:|---:|",
    ]
    for (stages, clock), ms in sorted(best.items()):
        lines.append(
            f"| {stages} | {clock} | {ms.mean():.3f} | {np.percentile(ms, 50):.3f} | {np.percentile(ms, 99):.3f} |"
        )
    lines += [
        "",
        f"Ratio four / two: {ratio['wall']:.2f}x (wall), {ratio['cpu']:.2f}x (CPU); target met: "
        f"{'yes' if max(ratio.values()) <= TARGET_RATIO else 'no'}.",
        "",
    ]
    (args.out / "stage_loop_cost.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
