"""The live runtime against the real clock, with modules whose delay is known (they sleep).

Every assertion here holds at any machine speed: counts, orderings, the policy's own invariants
read from the runner's records, and lower bounds that a sleep guarantees (a loaded machine only
lengthens a sleep). How many runs fit in a second, busy shares and latencies are real-time
figures: ``benchmarks/live_timing.py`` measures them against what the delays predict
(docs/live_timing.md)."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from heedful.bench.policies import AlwaysPolicy, IntervalPolicy, ParallelPolicy
from heedful.config import Config
from heedful.io.frame_source import ArraySource
from heedful.pipeline import Pipeline
from heedful.policy import HeedfulPolicy, Policy
from heedful.runtime.live import LiveFrame, LiveRunner
from heedful.runtime.offline import run_source
from heedful.runtime.replay import SimFrame, StreamSimulator
from heedful.runtime.workers import Mailbox
from heedful.synthetic import Actor, SlowTruthDetector, SlowTruthPose, SyntheticScene
from heedful.timebase import HOLD_FRAME

FPS = 30.0


def _scene(speed: float = 0.0, width: int = 640, height: int = 360) -> SyntheticScene:
    return SyntheticScene(
        width=width,
        height=height,
        fps=FPS,
        actors=[
            Actor("person", (60, 80), (70, 160), (speed, 0.0)),
            Actor("cup", (380, 280), (36, 44), class_id=41),
        ],
    )


def _source(scene: SyntheticScene, seconds: float, realtime: bool = True) -> ArraySource:
    images = [scene.render(i / FPS) for i in range(int(seconds * FPS))]
    return ArraySource(images, source_fps=FPS, realtime=realtime, name="synthetic")


class Counting:
    """Wraps a module's run to record how many runs of each module are in flight at once."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.active: dict[str, int] = {}
        self.most: dict[str, int] = {}
        self.overlap = 0  # runs that started while another module was running
        self.total_most = 0

    def wrap(self, module: SlowTruthDetector | SlowTruthPose, name: str) -> None:
        inner = module._detect if name == "detector" else module._estimate_one  # type: ignore[union-attr]

        def run(*args):  # type: ignore[no-untyped-def]
            with self.lock:
                self.active[name] = self.active.get(name, 0) + 1
                self.most[name] = max(self.most.get(name, 0), self.active[name])
                self.overlap += any(v for k, v in self.active.items() if k != name)
                self.total_most = max(self.total_most, sum(self.active.values()))
            try:
                return inner(*args)
            finally:
                with self.lock:
                    self.active[name] -= 1

        setattr(module, "_detect" if name == "detector" else "_estimate_one", run)


def _run(
    policy: Policy,
    det_ms: float,
    pose_ms: float | None,
    seconds: float = 2.0,
    speed: float = 0.0,
    realtime: bool = True,
    device: str = "separate",
    counting: Counting | None = None,
) -> tuple[LiveRunner, list[LiveFrame], SyntheticScene]:
    scene = _scene(speed)
    det = SlowTruthDetector(scene, det_ms)
    pose = SlowTruthPose(scene, pose_ms) if pose_ms is not None else None
    if counting is not None:
        counting.wrap(det, "detector")
        if pose is not None:
            counting.wrap(pose, "pose")
    pipe = Pipeline(det, pose, Config(), policy=policy)
    runner = LiveRunner(pipe, device=device)
    frames = list(runner.frames(_source(scene, seconds, realtime)))
    return runner, frames, scene


def test_mailbox_keeps_the_newest_frame_and_counts_drops() -> None:
    box = Mailbox(drop=True)
    for i in range(5):
        box.put(f"frame {i}", i)
    assert box.get() == "frame 4"
    assert box.dropped == 4 and list(box.dropped_indices) == [0, 1, 2, 3]
    box.close()
    assert box.get() is None


def _restarts_when_free(frames: list[LiveFrame], name: str) -> None:
    """``parallel``'s invariant, read from the runner's records: ``name`` starts again on the frame
    its previous result was fused on, or, when the result came in after that frame's decision, on
    the next processed frame; never later, and never while a run is in flight."""
    starts = [i for i, f in enumerate(frames) if name in f.started]
    arrivals = [i for i, f in enumerate(frames) if name in f.arrived]
    # the detector starts on the first frame; a pose module once the first boxes are fused
    first = 0 if name == "detector" else next(i for i, f in enumerate(frames) if "detector" in f.arrived)
    assert starts[0] == first and len(starts) >= 3
    for k, (a, b) in enumerate(zip(starts, starts[1:])):
        fused = [i for i in arrivals if a < i <= b]  # run k's result, fused before run k+1 started
        assert len(fused) == 1, (name, k, a, b, arrivals)
        assert b - fused[0] <= 1, f"{name} idle from frame {fused[0]} to {b}"
        assert frames[fused[0]].arrived_from[name] == frames[a].index  # the result of run k


def test_one_run_in_flight_per_module_and_modules_overlap() -> None:
    counting = Counting()
    runner, frames, _ = _run(ParallelPolicy(), det_ms=100, pose_ms=60, counting=counting)
    assert counting.most == {"detector": 1, "pose": 1}
    assert all(w.in_flight_max == 1 for w in runner.workers.values())
    assert counting.overlap > 0, "the detector and the pose module should run at the same time"
    # parallel re-runs a module on the first frame after it is free (how many runs that makes a
    # second on this machine is a real-time figure: benchmarks/live_timing.py)
    _restarts_when_free(frames, "detector")
    _restarts_when_free(frames, "pose")
    runs = runner.stats.summary(["detector", "pose"])["modules"]
    assert runs["detector"]["runs"] == sum("detector" in f.started for f in frames)
    # one run at a time, each sleeping its 100 ms (60 ms for pose): at most one run per 100 ms of
    # the run's wall time, plus the one in flight at its end (a sleep is never shorter than asked,
    # so this holds on any machine; a bound from the clip's 2 s did not: on a loaded machine the
    # realtime reader falls behind and the run lasts longer than its clip)
    wall = runner.stats.wall_s
    assert runs["detector"]["runs"] <= wall / 0.1 + 1 and runs["pose"]["runs"] <= wall / 0.06 + 1
    assert runs["detector"]["inference_ms_mean"] >= 100.0
    busy = runner.stats.modules["detector"].busy_s
    assert runs["detector"]["busy_share"] == pytest.approx(busy / runner.stats.wall_s)
    assert busy >= 0.1 * (runs["detector"]["runs"] - 1)  # every finished run slept its 100 ms


def test_shared_device_has_one_run_in_flight_in_all() -> None:
    counting = Counting()
    runner, frames, _ = _run(ParallelPolicy(), det_ms=60, pose_ms=40, device="shared", counting=counting)
    assert counting.total_most == 1 and counting.overlap == 0
    # runs queue behind each other: both modules keep running, each restarted once it is free
    assert runner.stats.modules["detector"].started >= 3 and runner.stats.modules["pose"].started >= 3
    _restarts_when_free(frames, "detector")


def test_synchronous_always_decides_on_the_newest_frame_and_drops_the_rest() -> None:
    runner, frames, _ = _run(AlwaysPolicy(), det_ms=100, pose_ms=50, seconds=2.0)
    s = runner.stats.summary(["detector", "pose"])
    indices = [f.index for f in frames]
    assert s["frames_received"] == 60
    assert s["frames_dropped"] == s["frames_received"] - s["frames_processed"] > 30
    assert sum(f.dropped_before for f in frames) == s["frames_dropped"]
    assert indices == sorted(indices) and np.diff(indices).max() >= 4  # >= 150 ms per frame: 4-5 periods
    # the newest frame is taken: the frame processed next is the last one that arrived while the
    # loop was busy (every one before it is dropped, none after it is skipped)
    assert all(f.index - prev.index == f.dropped_before + 1 for prev, f in zip(frames, frames[1:]))
    # a synchronous frame is ready no sooner than its modules took (a bound from the sleeps)
    assert min(f.latency_ms for f in frames[1:]) >= 150.0
    assert all(f.started == ["detector", "pose"] for f in frames[1:])


def test_async_loop_keeps_up_where_the_synchronous_one_cannot() -> None:
    _, heedful, _ = _run(HeedfulPolicy(), det_ms=100, pose_ms=50)
    _, always, _ = _run(AlwaysPolicy(), det_ms=100, pose_ms=50)
    # the synchronous loop cannot answer sooner than its modules take (100 + 50 ms: a lower bound
    # a loaded machine only raises); the async one never waits for a run, so it answers sooner
    # and keeps more frames, one run against the other (the figures: benchmarks/live_timing.py)
    lat_h = np.median([f.latency_ms for f in heedful])
    lat_a = np.median([f.latency_ms for f in always])
    assert lat_a >= 150 and lat_h < lat_a
    assert sum(f.dropped_before for f in heedful) < sum(f.dropped_before for f in always)
    # no async frame waited for its module: a run's result is fused on a later frame than the one
    # that started it (100 ms at 30 FPS: 3 frames later at least, by the sleep)
    lateness = [f.index - f.arrived_from["detector"] for f in heedful if "detector" in f.arrived]
    assert lateness and min(lateness) >= 3


def _center_error(frames: list[LiveFrame], scene: SyntheticScene, at_job: bool = False) -> list[float]:
    """Distance of the person track's centre from the true centre, on frames where a late
    detection was fused (``at_job``: the truth at the frame the detection was computed on)."""
    errs = []
    for f in frames:
        if "detector" not in f.arrived or f.index < 20:
            continue
        t = f.arrived_from["detector"] / FPS if at_job else f.t
        truth = scene.truth(t)
        person = truth.xyxy[truth.class_name == "person"][0]
        track = next(d["xyxy"] for d in f.record.tracks if d["class"] == "person")
        errs.append(float(np.hypot(*((np.add(track[:2], track[2:]) - (person[:2] + person[2:])) / 2))))
    return errs


def test_late_detections_are_fused_at_their_own_time_and_predicted_to_now() -> None:
    speed = 150.0  # px/s: a 100 ms-late detection applied as if it were of now would be 15 px behind
    _, frames, scene = _run(ParallelPolicy(), det_ms=100, pose_ms=None, seconds=3.0, speed=speed)
    lateness = [f.index - f.arrived_from["detector"] for f in frames if "detector" in f.arrived]
    assert np.median(lateness) >= 3, "the detector's results should arrive several frames late"
    now_err = _center_error(frames, scene)
    job_err = _center_error(frames, scene, at_job=True)
    assert len(now_err) >= 10
    assert np.median(now_err) < 4.0, now_err
    assert np.median(job_err) > 12.0  # the state is of now, not of the frame the detection saw


def test_late_poses_are_carried_from_their_own_time() -> None:
    speed = 150.0
    _, frames, scene = _run(ParallelPolicy(), det_ms=30, pose_ms=120, seconds=3.0, speed=speed)
    pose_late = [f.index - f.arrived_from["pose"] for f in frames if "pose" in f.arrived]
    assert np.median(pose_late) >= 3
    rel = SlowTruthPose(scene, 0)._rel
    errs = []
    for f in frames[30:]:
        poses = f.record.poses
        if poses is None or not len(poses):
            continue
        person = scene.truth(f.t)
        box = person.xyxy[person.class_name == "person"][0]
        truth_xy = box[:2] + rel * (box[2:] - box[:2])
        errs.append(float(np.median(np.hypot(*(poses.xy[0] - truth_xy).T))))
    assert len(errs) > 30 and np.median(errs) < 8.0, errs


def test_fast_file_mode_never_drops_and_still_overlaps_modules() -> None:
    counting = Counting()
    runner, frames, _ = _run(ParallelPolicy(), 40, 25, seconds=1.0, realtime=False, counting=counting)
    assert [f.index for f in frames] == list(range(30))
    assert runner.stats.dropped == 0 and counting.overlap > 3
    assert counting.most == {"detector": 1, "pose": 1}


def test_a_file_read_fast_lands_each_result_on_the_frame_it_would_live() -> None:
    # a 2 FPS file whose frames the loop could take in a millisecond each, the detector on every
    # fourth: a 30 ms detection is back long before the next frame would arrive live (500 ms), so
    # it is fused on the next frame, not on the one the loop has raced to by then (the fourth,
    # where the policy wants the detector again and waits for it); held a frame, on the frame it
    # was started on
    scene = _scene()
    images = [scene.render(i / 2.0) for i in range(24)]
    for hold, late in ((0.0, 1), (HOLD_FRAME, 0)):
        pipe = Pipeline(SlowTruthDetector(scene, 30), None, Config(), policy=IntervalPolicy(4))
        runner = LiveRunner(pipe) if hold == 0.0 else LiveRunner(pipe, hold_s=hold)
        frames = list(runner.frames(ArraySource(images, source_fps=2.0, realtime=False)))
        lateness = [f.index - f.arrived_from["detector"] for f in frames if "detector" in f.arrived]
        assert len(frames) == 24 and len(lateness) == 6
        assert set(lateness) == {late}, (hold, lateness)


def _live_and_simulated(
    det_ms: float, pose_ms: float, hold_s: float | str = 0.0
) -> tuple[list[LiveFrame], list[SimFrame], Pipeline]:
    """heedful on a 45-frame file read fast with every cost fixed (the detector at ``det_ms``, a
    pose crop at ``pose_ms``; the modules themselves answer in 2 ms), and on the simulated clock
    with the same costs, both holding each frame ``hold_s``; (live frames, simulated frames, the
    live loop)."""
    scene = _scene(speed=120.0)
    images = [scene.render(i / FPS) for i in range(45)]

    def modules(delay_ms: float) -> tuple[SlowTruthDetector, SlowTruthPose]:
        det, pose = SlowTruthDetector(scene, delay_ms), SlowTruthPose(scene, delay_ms)
        for module, ms in ((det, det_ms), (pose, pose_ms)):
            module.cost.prior_ms, module.cost.fixed = ms, True
        return det, pose

    live_pipe = Pipeline(*modules(2.0), Config(), policy=HeedfulPolicy())
    runner = LiveRunner(live_pipe, hold_s=hold_s)
    live = list(runner.frames(ArraySource(images, source_fps=FPS, realtime=False)))
    sim_pipe = Pipeline(*modules(0.0), Config(), policy=HeedfulPolicy())
    sim = StreamSimulator(
        sim_pipe, lambda i: det_ms, lambda i, boxes: pose_ms * len(boxes), device="separate", loop_ms=0.0,
        hold_s=hold_s,
    ).run(ArraySource(images, source_fps=FPS, realtime=False))  # fmt: skip
    return live, sim, live_pipe


def test_a_file_read_fast_with_fixed_costs_follows_the_simulated_clock() -> None:
    # every cost fixed (``heedful run --costs``): a result lands at its frame's time plus its
    # cost, as on the benchmark's clock, whether the module came back sooner (a 2 ms sleep, held)
    # or later; so the file's run makes the decisions the simulator makes, on any machine
    live, sim, _ = _live_and_simulated(50.0, 45.0)
    assert [f.started for f in live] == [f.started for f in sim]
    assert [sorted(f.arrived) for f in live] == [sorted(f.arrived) for f in sim]
    assert [f.pose_started for f in live] == [f.pose_started for f in sim]
    late = [f.index - f.arrived_from["detector"] for f in live if "detector" in f.arrived]
    assert late and set(late) == {2}  # 50 ms at 30 FPS: two frames on, though back in 2 ms


def test_a_held_frame_fuses_the_runs_it_started_as_the_simulated_clock_does() -> None:
    # ``hold_s``: a frame waits for the runs it started that land within the hold (paced: by
    # their fixed cost), at most a frame period, so the 20 ms detection is fused on its own
    # frame, not on the next; the file's run still makes the simulator's decisions, and the
    # simulator reports the wait
    live, sim, live_pipe = _live_and_simulated(20.0, 10.0, hold_s=0.03)
    assert [f.started for f in live] == [f.started for f in sim]
    assert [sorted(f.arrived) for f in live] == [sorted(f.arrived) for f in sim]
    assert [f.pose_started for f in live] == [f.pose_started for f in sim]
    late = [f.index - f.arrived_from["detector"] for f in live if "detector" in f.arrived]
    assert late and set(late) == {0}
    held = [f.hold_ms for f in sim if "detector" in f.started]
    assert held and min(held) == pytest.approx(20.0)
    assert all(f.hold_ms == 0.0 for f in sim if not f.started)
    # read fast with measured costs: a quick detection waited for is fused on its own frame too
    scene = _scene(speed=120.0)
    images = [scene.render(i / FPS) for i in range(10)]
    det = SlowTruthDetector(scene, 5.0)
    frames = list(
        LiveRunner(Pipeline(det, None, Config(), policy=ParallelPolicy()), hold_s=2.0).frames(
            ArraySource(images, source_fps=FPS, realtime=False)
        )
    )
    assert all(f.arrived == ["detector"] and f.arrived_from["detector"] == f.index for f in frames)
    with pytest.raises(ValueError, match="hold"):
        LiveRunner(live_pipe, hold_s=-1.0)


def test_a_frame_held_for_a_frame_waits_for_the_runs_that_land_within_it() -> None:
    # ``hold_s="frame"``: up to a frame period (33 ms here), for the runs expected to land within
    # it: paced, the 20 ms detection and the 10 ms pose crops are fused on their own frame, as on
    # the simulated clock; a 60 ms detection is never waited for (the frame is not held for it)
    live, sim, _ = _live_and_simulated(20.0, 10.0, hold_s="frame")
    assert [f.started for f in live] == [f.started for f in sim]
    assert [sorted(f.arrived) for f in live] == [sorted(f.arrived) for f in sim]
    late = [f.index - f.arrived_from["detector"] for f in live if "detector" in f.arrived]
    assert late and set(late) == {0}
    assert max(f.hold_ms for f in sim) <= 1000.0 / FPS + 1e-6
    slow, slow_sim, _ = _live_and_simulated(60.0, 10.0, hold_s="frame")
    assert all(f.index > f.arrived_from["detector"] for f in slow if "detector" in f.arrived)
    assert all(f.hold_ms < 60.0 for f in slow_sim)
    # read fast with measured costs: a module whose estimate is past the frame period is not
    # waited for, one within it is
    scene = _scene(speed=120.0)
    images = [scene.render(i / FPS) for i in range(10)]
    for delay_ms, own_frame in ((5.0, True), (80.0, False)):
        det = SlowTruthDetector(scene, delay_ms)
        det.cost.prior_ms, det.cost.fixed = delay_ms, False  # measured: not paced
        runner = LiveRunner(Pipeline(det, None, Config(), policy=ParallelPolicy()), hold_s="frame")
        waits: list[float] = []  # what each hold of a run just started waited, s
        hold = runner._hold

        def spy(
            name: str, ctx: Any, arrived: Any, arrival: float, _h: Any = hold, _w: list[float] = waits
        ) -> float:
            _w.append(_h(name, ctx, arrived, arrival))
            return _w[-1]

        runner._hold = spy  # type: ignore[method-assign]
        frames = list(runner.frames(ArraySource(images, source_fps=FPS, realtime=False)))
        fused = [f for f in frames[1:] if "detector" in f.arrived]
        assert fused and all((f.arrived_from["detector"] == f.index) == own_frame for f in fused)
        # held for the quick run; never for one its estimate cannot land within the frame
        assert any(w > 0 for w in waits) if own_frame else waits and all(w == 0.0 for w in waits)
    with pytest.raises(ValueError, match="frame"):
        LiveRunner(Pipeline(det, None, Config(), policy=ParallelPolicy()), hold_s="soon")


def test_a_module_holding_the_gil_runs_in_a_process() -> None:
    scene = _scene()
    det = SlowTruthDetector(scene, 60, spin=True)
    pipe = Pipeline(det, None, Config(), policy=ParallelPolicy())
    runner = LiveRunner(pipe)
    frames = []
    for f in runner.frames(_source(scene, 3.0)):
        frames.append(f)
        if f.index == 5:
            assert runner._remote, "the spinning detector should run in a child process"
    assert sum("detector" in f.arrived for f in frames) >= 10
    assert len(frames[-1].record.tracks) == 2
    # the child's measured times reach the parent's estimate: a 60 ms spin is never measured
    # shorter (a loaded machine only makes it longer; the cost itself is the truth module's fixed one)
    assert det.cost.count >= 5 and min(det.cost.recent) >= 59.0


def test_run_source_writes_the_live_figures(tmp_path: Path) -> None:
    scene = _scene(speed=60.0)
    pipe = Pipeline(SlowTruthDetector(scene, 50), SlowTruthPose(scene, 30), Config())
    summary = run_source(pipe, _source(scene, 1.5), tmp_path, progress=False)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == json.loads(json.dumps(summary))
    for key in (
        "frames_received",
        "frames_processed",
        "frames_dropped",
        "latency_ms_mean",
        "latency_ms_p95",
        "cpu_percent",
    ):
        assert key in summary
    assert summary["frames_received"] == 45 and summary["mode"] == "realtime"
    assert summary["frames"] == summary["frames_processed"]
    for name in ("detector", "pose"):
        assert {"runs", "inference_ms_mean", "inference_ms_p95", "busy_share"} <= set(
            summary["modules"][name]
        )
    lines = [json.loads(x) for x in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert len(lines) == summary["frames_processed"]
    for line in lines:
        assert line["ready_wall"] >= line["arrival_wall"]
        assert line["latency_ms"] == pytest.approx(
            (line["ready_wall"] - line["arrival_wall"]) * 1000, abs=0.01
        )
        assert set(line["age_ms"]) <= {"detector", "pose"}
    assert "detector" in lines[-1]["age_ms"] and summary["modules"]["detector"]["runs"] >= 1
    assert summary["modules"]["detector"]["runs"] == sum("detector" in x["ran"] for x in lines)


@pytest.mark.slow
def test_real_models_in_real_time_heedful_keeps_up_where_always_cannot(
    tmp_path: Path, shared_data: Path
) -> None:
    """30 FPS, the first 150 frames of a webcam clip played in real time with the offline models."""
    from heedful.bench.policies import make_policy
    from heedful.io.sources import open_source
    from heedful.modules.registry import build_detector, build_pose

    clip = shared_data / "clips" / "seated-webcam.mp4"
    summaries = {}
    for name in ("heedful", "always"):
        det, pose = build_detector("auto", shared_data / "models"), build_pose("wholebody")
        pipe = Pipeline(det, pose, Config(), policy=make_policy(name))
        with open_source(clip, realtime=True) as source:
            assert source.fps == pytest.approx(30.0)
            summaries[name] = run_source(
                pipe, source, tmp_path / name, max_frames=150, progress=False, warmup=True
            )
        lines = [json.loads(x) for x in (tmp_path / name / "frames.jsonl").read_text().splitlines()]
        latency = [x["latency_ms"] for x in lines]
        third = len(latency) // 3
        # bounded over the whole clip: the last third is not slower than the first by much
        assert np.median(latency[-third:]) < 2.0 * np.median(latency[:third]) + 50
    h, a = summaries["heedful"], summaries["always"]
    assert h["frames_received"] == a["frames_received"] == 150
    assert h["latency_ms_p95"] < a["latency_ms_p95"]
    assert h["frames_dropped"] <= a["frames_dropped"]
    # the synchronous loop drops frames where its models take longer than a frame period (here:
    # 2 cores, about 100 ms a frame); on hardware fast enough to keep up it need not
    per_frame_ms = sum((m["inference_ms_mean"] or 0.0) * m["runs"] for m in a["modules"].values()) / max(
        a["frames_processed"], 1
    )
    if per_frame_ms > 1.5 * 1000.0 / 30.0:
        assert a["frames_dropped"] > 0.3 * 150 * (1 - (1000.0 / 30.0) / per_frame_ms)


def test_cli_takes_the_live_flags(
    tmp_path: Path, shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from heedful.cli import build_parser, main

    args = build_parser().parse_args(["bench", "--source", "a.mp4", "--out", "o", "--live"])
    assert args.live is True
    args = build_parser().parse_args(
        ["run", "--source", "a.mp4", "--out", "o", "--realtime", "--policy", "always"]
    )
    assert args.realtime and args.policy == "always" and args.device_model == "separate"
    clip = shared_data / "clips" / "carphone-seated.mp4"
    argv = ["run", "--source", str(clip), "--out", str(tmp_path / "o"), "--pose", "none", "--policy", "bogus"]
    assert main(argv) == 2
    assert "bogus" in capsys.readouterr().err


@pytest.mark.slow
def test_live_vs_sim_reports_the_gap_per_policy(tmp_path: Path, shared_data: Path) -> None:
    from heedful.runtime.compare import RUNS_TOLERANCE_PCT, live_vs_sim

    clip = shared_data / "clips" / "carphone-seated.mp4"  # 120 frames of 176x144 at 30 FPS
    out = live_vs_sim(clip, ["parallel", "always"], cache_dir=tmp_path, max_frames=60)
    assert set(out) == {"parallel", "always"}
    for name, r in out.items():
        assert r["sim_policy"] == ("parallel" if name == "always" else name)
        assert min(r["runs"]["detector"]) > 0
        for m, (live, sim) in r["runs"].items():
            assert r["gap_pct"][m] == pytest.approx(100 * abs(live - sim) / max(sim, 1))
        assert r["within_tolerance"] == all(g <= RUNS_TOLERANCE_PCT for g in r["gap_pct"].values())
        assert set(r["live_clock"]["runs"]) == set(r["runs"])
        assert r["live"]["frames_received"] == 60


class _Recorder:
    """A recording sink: keeps what it is given; ``fail_at``: raises on that frame."""

    def __init__(self, name: str, log: str = "full", fail_at: int | None = None) -> None:
        self.name, self.log, self.fail_at = name, log, fail_at
        self.records: list[dict] = []
        self.shapes: list[tuple[int, ...]] = []
        self.closed = 0

    def write(self, image: np.ndarray, record: dict) -> None:
        if self.fail_at is not None and record["index"] == self.fail_at:
            raise OSError("disk full")
        self.records.append(record)
        self.shapes.append(image.shape)

    def close(self) -> None:
        self.closed += 1


def test_sinks_get_every_frame_at_their_level_and_a_failing_one_stops_alone(tmp_path: Path) -> None:
    scene = _scene(speed=60.0)
    pipe = Pipeline(SlowTruthDetector(scene, 5), SlowTruthPose(scene, 5), Config())
    full, compact, bad = _Recorder("full"), _Recorder("compact", log="compact"), _Recorder("bad", fail_at=3)
    source = _source(scene, 1.0, realtime=False)
    summary = run_source(pipe, source, tmp_path, progress=False, sinks=[full, bad, compact])
    lines = [json.loads(x) for x in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert len(lines) == summary["frames"] == 30 == len(full.records) == len(compact.records)
    assert [r["index"] for r in full.records] == [x["index"] for x in lines]
    assert "stream" in full.records[0] and "stream" in compact.records[0] and "stream" not in full.records[1]
    assert full.shapes[0] == (scene.height, scene.width, 3)
    # the full level has every decision's gain; the compact one, as written to frames.jsonl, does not
    assert "gain" in full.records[5]["decisions"]["detector"]
    assert "gain" not in compact.records[5]["decisions"]["detector"]
    assert compact.records == lines
    assert len(bad.records) == 3 and "OSError: disk full" in summary["sink_errors"]["bad"]
    assert full.closed == bad.closed == compact.closed == 1
