"""Instructions per frame of the scheduling loop, counted by valgrind (docs/loop_instructions.md).

    python benchmarks/loop_instructions.py [--frames 100] [--out docs]

Wall-clock loop costs on a shared machine drift with the host's load (docs/loop_cost.md: the same
code measured up to 1.5x slower at one time than at another); an instruction count does not. Each
case runs ``Pipeline.step`` on the loop-cost scene (``loop_cost.scene_with``; variant heedful,
modules in the loop's own thread so that valgrind's serialised threads add nothing) under
``valgrind --tool=cachegrind --cache-sim=no`` twice, for ``warmup`` and ``warmup + frames``
frames, and reports the difference per frame: start-up, imports and rendering cancel out. The
count includes the truth modules' calls (a few hundred thousand instructions). Valgrind does not
run AVX-512, so OpenCV takes other vector paths than natively: the count weighs the image work
differently from the CPU and is best read for the Python side. Needs ``valgrind`` on the PATH.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TRACK_COUNTS = (1, 5, 20)
WARMUP = 20

DRIVER = """
import sys
sys.path.insert(0, {bench!r})
from loop_cost import config, scene_with
from heedful.pipeline import Pipeline
from heedful.synthetic import TruthDetector, TruthPose
from heedful.types import Frame
n, total, steps = {n}, {total}, {steps}
scene = scene_with(n)
pipe = Pipeline(TruthDetector(scene), TruthPose(scene), config("heedful", "loop"))
images = [scene.render(i / scene.fps) for i in range(total)]  # every run renders the same frames
for i in range(steps):
    pipe.step(Frame(i, i / scene.fps, images[i], "synthetic"))
"""


def instructions(n: int, total: int, steps: int) -> int:
    """Instructions valgrind counts for a process stepping the loop ``steps`` frames."""
    code = DRIVER.format(bench=str(ROOT / "benchmarks"), n=n, total=total, steps=steps)
    cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null"]
    out = subprocess.run([*cmd, sys.executable, "-c", code], capture_output=True, text=True)
    match = re.search(r"I\s+refs:\s+([\d,]+)", out.stderr)
    if out.returncode != 0 or match is None:
        raise RuntimeError(f"valgrind run failed (exit {out.returncode}):\n{out.stderr[-2000:]}")
    return int(match.group(1).replace(",", ""))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100, help="frames counted after the warm-up")
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("valgrind is not on the PATH: install it (apt install valgrind) to count instructions")
        return 2
    if args.frames < 1:
        ap.error("--frames must be at least 1")
    total = WARMUP + args.frames
    cases = []
    for n in TRACK_COUNTS:
        short, long = instructions(n, total, WARMUP), instructions(n, total, total)
        per_frame = (long - short) / args.frames
        cases.append({"tracks": n, "instructions_per_frame": round(per_frame)})
        print(f"{n:3d} tracks: {per_frame / 1e6:.2f} M instructions per frame")
    report = {
        "frames": args.frames,
        "warmup": WARMUP,
        "variant": "heedful",
        "modules": "loop",
        "cases": cases,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "loop_instructions.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [
        "# Loop instructions per frame (valgrind)",
        "",
        "`python benchmarks/loop_instructions.py`: the loop-cost scene, variant heedful, modules in the",
        f"loop's thread, {args.frames} frames after {WARMUP}; instructions of the whole step, truth modules",
        "included (the script's docstring says what the count weighs). Deterministic: compare runs",
        "directly.",
        "",
        "| tracks | M instructions per frame |",
        "|---:|---:|",
        *[f"| {c['tracks']} | {c['instructions_per_frame'] / 1e6:.2f} |" for c in cases],
        "",
    ]
    (args.out / "loop_instructions.md").write_text("\n".join(lines))
    print(f"wrote {args.out / 'loop_instructions.json'} and {args.out / 'loop_instructions.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
