"""Do the module threads of the live runtime overlap? (docs/benchmark.md, "Live runtime")

    python benchmarks/live_overlap.py [--clip CLIP] [--runs 20] [--repeats 3]

On one frame of the clip (its first person box for the pose module): the detector ``runs`` times
and the pose module ``runs / 2`` times one after another, then the same two loops in two threads at
once; if inference released no GIL the concurrent wall time would be the sequential one (on a loaded
2-core machine it may be anyway: both models already use both cores). Then a pure-Python counter
thread beside each module: its longest stall against the module's run time tells whether the call
holds the GIL (a stall as long as a run) or not (stalls of an OS time slice).
Best (lowest) wall time of ``repeats``; the machine's load average is printed beside.
"""

from __future__ import annotations

import argparse
import os
import threading
import time
from collections.abc import Callable

from heedful.io.sources import open_source
from heedful.modules.registry import build_detector, build_pose
from heedful.paths import data_root


def _timed(fn: Callable[[], object]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _counter(work: Callable[[], object]) -> tuple[float, float]:
    """A pure-Python thread counting while ``work`` runs: (millions of iterations per second, the
    longest stall between two iterations in ms). A call that held the GIL would stall it for the
    whole call; one that releases it stalls it only as long as the OS gives the core to others."""
    stop, out = threading.Event(), [0, 0.0]

    def spin() -> None:
        n, worst, last = 0, 0.0, time.perf_counter()
        while not stop.is_set():
            n += 1
            now = time.perf_counter()
            worst, last = max(worst, now - last), now
        out[0], out[1] = n, worst

    thread = threading.Thread(target=spin)
    start = time.perf_counter()
    thread.start()
    work()
    stop.set()
    thread.join()
    return out[0] / (time.perf_counter() - start) / 1e6, out[1] * 1000.0


def main() -> None:
    root = data_root()
    default = str(root / "clips" / "seated-webcam.mp4") if root else None
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clip", default=default)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    with open_source(args.clip) as source:
        frame = next(iter(source))
    det, pose = build_detector("auto"), build_pose("wholebody")
    assert pose is not None
    found = det(frame)
    boxes = found.xyxy[found.class_name == "person"][:1]
    for _ in range(3):  # lazy initialisation
        det(frame)
        pose(frame, boxes)
    n_det, n_pose = args.runs, max(1, args.runs // 2)

    def run_det() -> None:
        for _ in range(n_det):
            det(frame)

    def run_pose() -> None:
        for _ in range(n_pose):
            pose(frame, boxes)

    def concurrent() -> None:
        threads = [threading.Thread(target=run_det), threading.Thread(target=run_pose)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

    rows = []
    for _ in range(args.repeats):
        t_det, t_pose, t_both = _timed(run_det), _timed(run_pose), _timed(concurrent)
        rows.append((t_det + t_pose, t_both, t_det / n_det * 1000, t_pose / n_pose * 1000))
    seq, both, det_ms, pose_ms = min(rows, key=lambda r: r[0] + r[1])
    print(f"load average {os.getloadavg()[0]:.1f}, {os.cpu_count()} CPUs")
    print(f"detector {det_ms:.1f} ms/run, pose {pose_ms:.1f} ms/crop (alone)")
    print(
        f"{n_det} detector + {n_pose} pose runs: sequential {seq:.2f} s, in two threads {both:.2f} s "
        f"({100 * (1 - both / seq):.0f} % less)"
    )
    # control: one C call that keeps the GIL throughout (builtin sum over a range)
    held_ms = _timed(lambda: sum(range(3_000_000))) * 1000

    def hold() -> None:
        for _ in range(10):
            sum(range(3_000_000))

    works = (("sleep", lambda: time.sleep(1.0)), ("the detector", run_det), ("pose", run_pose))
    for name, work in (*works, (f"a {held_ms:.0f} ms C call holding the GIL (control)", hold)):
        rate, stall = _counter(work)
        print(f"python counter thread beside {name}: {rate:.1f} M it/s, longest stall {stall:.1f} ms")


if __name__ == "__main__":
    main()
