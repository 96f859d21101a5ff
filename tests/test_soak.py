"""Soak: one hour of a 30 FPS stream (108,000 frames) through ``heedful run``'s loop, in bounded memory.

A robot runs for days; whatever the loop keeps per frame, per run or per track that is never let go
shows up as growth here. The stream replays a 30-second scene of a 64x48 camera (tiny frames: the
loop's cost, not the image size, is what is soaked) with the synthetic truth modules: a person
walks in, stands, walks out; a cup is put down and taken away; a second person crosses; the scene
is empty for a while; so in the hour 360 tracks and 240 pose memos are born and die. It goes
through :func:`heedful.runtime.offline.run_source` (the live runtime, module workers, the module
guards, the real JSONL sink) exactly as ``heedful run`` on a file read as fast as possible.

Measured on 2 cores shared with other jobs: 102 s for the 108,000 frames at load average 2 (0.94
ms per frame, the test 108 s), 134 s at load average 4-5 (the test 140 s); the second half of the
hour +1,285 blocks (of 356,000) and +0.1 MiB resident. A busier scene costs more per frame: about 1 ms more while a person is
tracked (the pose rewards and carried poses), which is why people are in view a quarter of the time.

A probe on the reader thread samples, every 5 minutes of stream (always at the same phase of the
scene, so the samples are comparable), the memory (``sys.getallocatedblocks``: every live Python
object, floats included; and the resident set size), the open files and threads, and the sizes of
the loop's per-track state. Asserted: the second half of the hour grows by less than a few
thousand blocks and 8 MiB (a list of every frame's latency alone would add 54,000 blocks), track
counts, pose memos and the rest stay at what the scene holds, no file or thread is leaked, and
frames.jsonl has one whole, valid line per frame, indexed 0..107999.
"""

from __future__ import annotations

import gc
import json
import os
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from heedful.config import Config
from heedful.io.frame_source import ArraySource
from heedful.pipeline import Pipeline
from heedful.runtime.offline import run_source
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose

FPS = 30.0
SECONDS = 3600  # one hour: never shortened
PERIOD_S = 30.0  # the scene repeats every 30 s
SAMPLE_EVERY_S = 300.0  # a multiple of the period
WIDTH, HEIGHT = 64, 48


class PeriodicScene(SyntheticScene):
    """A :class:`SyntheticScene` whose actors repeat every ``PERIOD_S`` seconds."""

    def truth(self, t: float):  # type: ignore[no-untyped-def]
        return super().truth(t % PERIOD_S)

    def render(self, t: float) -> np.ndarray:
        return super().render(t % PERIOD_S)


def _walk(x0: float, y: float, vx: float, t_in: float, walk: float, stand: float, **kw: Any) -> list[Actor]:
    """A person walking in for ``walk`` s, standing ``stand`` s, then walking on until out of view."""
    size = (10.0, 22.0)
    x1 = x0 + vx * walk
    return [
        Actor("person", (x0, y), size, (vx, 0.0), t_in=t_in, t_out=t_in + walk, **kw),
        Actor("person", (x1, y), size, (0.0, 0.0), t_in=t_in + walk, t_out=t_in + walk + stand, **kw),
        Actor("person", (x1, y), size, (vx, 0.0), t_in=t_in + walk + stand, t_out=t_in + walk + stand + 6, **kw),
    ]  # fmt: skip


def soak_scene() -> PeriodicScene:
    actors = [
        *_walk(-10.0, 12.0, 20.0, 0.0, 1.2, 2.0),
        Actor("cup", (44.0, 34.0), (6.0, 8.0), class_id=41, color=(60, 200, 60), t_in=3.0, t_out=12.0),
        *_walk(64.0, 20.0, -25.0, 4.0, 3.0, 0.0, color=(60, 60, 200)),
    ]
    return PeriodicScene(WIDTH, HEIGHT, FPS, actors)


def _rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:  # not Linux: the peak instead
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _open_files() -> int:
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:
        return -1


class Probe:
    """Frames of the replayed stream; every ``every`` frames it samples the process and the loop."""

    def __init__(self, scene: PeriodicScene, frames: int, every: int) -> None:
        self.frames, self.every = frames, every
        period = int(round(PERIOD_S * FPS))
        self.images = [scene.render(i / FPS) for i in range(period)]
        self.pipeline: Pipeline | None = None
        self.samples: list[dict[str, Any]] = []
        self.tracks_max = self.memos_max = 0

    def __iter__(self) -> Iterator[np.ndarray]:
        images = self.images
        for i in range(self.frames):
            if i % self.every == 0:
                self.sample(i)
            if self.pipeline is not None and i % 30 == 0:
                self.tracks_max = max(self.tracks_max, len(self.pipeline.tracker))
                self.memos_max = max(self.memos_max, len(self.pipeline.memory))
            yield images[i % len(images)]
        self.sample(self.frames)

    def sample(self, index: int) -> None:
        gc.collect()
        pipe = self.pipeline
        self.samples.append(
            {
                "frame": index,
                "blocks": sys.getallocatedblocks(),
                "rss": _rss_bytes(),
                "files": _open_files(),
                "threads": threading.active_count(),
                "tracks": len(pipe.tracker) if pipe else 0,
                "memos": len(pipe.memory) if pipe else 0,
                "pending": len(pipe.pose_pending) if pipe else 0,
                "relevance": len(pipe.relevance) if pipe else 0,
                "repairs": len(pipe.timebase.repairs) if pipe else 0,
                "next_id": pipe.tracker._next_id if pipe else 0,
            }
        )


def soak(out: Path, seconds: float = SECONDS) -> tuple[dict[str, Any], Probe, float]:
    """Run the stream; returns the summary, the probe and the wall time (s)."""
    scene = soak_scene()
    probe = Probe(scene, int(round(seconds * FPS)), int(round(SAMPLE_EVERY_S * FPS)))
    pipeline = Pipeline(TruthDetector(scene), TruthPose(scene), Config())
    probe.pipeline = pipeline
    source = ArraySource(probe, source_fps=FPS, name="soak")
    start = time.perf_counter()
    with source:
        summary = run_source(pipeline, source, out, progress=False)
    return summary, probe, time.perf_counter() - start


def check_log(path: Path, frames: int) -> int:
    """Every line whole, valid JSON, indexed 0.. in order; returns the number of people seen."""
    people = set()
    with open(path, "rb") as f:
        for i, raw in enumerate(f):
            assert raw.endswith(b"\n"), f"line {i} is not terminated"
            record = json.loads(raw)
            assert record["index"] == i, f"line {i} has index {record['index']}"
            assert not record["faults"], f"frame {i}: {record['faults']}"
            people.update(t["id"] for t in record["tracks"] if t["class"] == "person")
    assert i + 1 == frames, f"{i + 1} lines for {frames} frames"
    return len(people)


@pytest.mark.slow
def test_one_hour_stream_runs_in_bounded_memory(tmp_path: Path) -> None:
    frames = int(SECONDS * FPS)
    summary, probe, wall = soak(tmp_path, SECONDS)
    print(f"\nsoak: {frames} frames in {wall:.0f} s wall ({wall / frames * 1000:.2f} ms per frame)")
    for s in probe.samples:
        print(f"  frame {s['frame']:>6}: {s['blocks']:>8} blocks, rss {s['rss'] / 2**20:6.1f} MiB, "
              f"{s['files']} files, {s['threads']} threads, {s['tracks']} tracks")  # fmt: skip
    assert summary["frames"] == frames and summary["frames_dropped"] == 0
    assert summary["stopped_by"] == "end of source"
    assert all(v["total"] == 0 for v in summary["faults"].values()), summary["faults"]

    # memory: the second half of the hour (same phase of the scene) does not grow
    mid = next(s for s in probe.samples if s["frame"] >= frames // 2)
    end = probe.samples[-1]
    assert end["blocks"] - mid["blocks"] < 5_000, (mid, end)
    assert end["rss"] - mid["rss"] < 8 * 2**20, (mid, end)
    # per-track state stays at what the scene holds (at most 3 actors at once)
    assert probe.tracks_max <= 6 and probe.memos_max <= 4
    assert max(s["pending"] for s in probe.samples) <= 3
    assert max(s["relevance"] for s in probe.samples) <= 6
    assert max(s["repairs"] for s in probe.samples) == 0
    # no leaked files or threads (from the second sample on, as for the files: at frame 0 a thread
    # of an earlier test in the same process may still be finishing)
    assert len({s["files"] for s in probe.samples[1:]}) == 1, [s["files"] for s in probe.samples]
    threads = [s["threads"] for s in probe.samples[1:]]
    assert max(threads) - threads[0] <= 0, threads
    # tracks were born and died all along: two people per period
    assert end["next_id"] > 2 * SECONDS / PERIOD_S
    people = check_log(tmp_path / "frames.jsonl", frames)
    assert people >= 2 * SECONDS / PERIOD_S
