"""Module faults contained at the module boundary (heedful.modules.guard), on synthetic scenes.

Every fault is produced with :class:`heedful.modules.faults.FaultInjector` around the truth
modules, so each test knows exactly which call fails. What is checked each time: the loop went
on (one record per frame, indices contiguous), what the record and the summary say (kind, the
reason a user reads, the frame), the backoff in stream time, and that the tracker's estimates
carried the state meanwhile.
"""

from __future__ import annotations

import json
import logging
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

from heedful.config import Config, ConfigError, PoseRewardParams, config_from_dict
from heedful.io.frame_source import ArraySource
from heedful.modules.faults import FaultInjector
from heedful.modules.guard import GuardedModule, GuardParams
from heedful.pipeline import FrameRecord, Pipeline
from heedful.runtime.live import LiveRunner, warm_up
from heedful.runtime.offline import run_source
from heedful.synthetic import (
    Actor,
    SlowTruthDetector,
    SlowTruthPose,
    SyntheticScene,
    TruthDetector,
    TruthPose,
)
from heedful.types import Frame

FPS = 30.0
W, H = 160, 120
EVERY_FRAME = {"detector": 0.0, "pose": 0.0}  # lambda 0: each module is wanted on every frame


def scene(speed: float = 20.0, people: int = 1) -> SyntheticScene:
    actors = [Actor("person", (20, 20), (30, 70), (speed, 0.0), color=(200, 60, 60))]
    if people == 2:
        actors.append(Actor("person", (100, 30), (30, 70), (-speed / 2, 0.0), color=(60, 60, 200)))
    actors.append(Actor("cup", (70, 90), (16, 20), class_id=41, color=(60, 200, 60)))
    return SyntheticScene(W, H, FPS, actors)


def run(
    sc: SyntheticScene,
    detector: object,
    pose: object | None,
    seconds: float = 2.0,
    guard: GuardParams | None = None,
    lambdas: dict[str, float] | None = None,
    pose_params: PoseRewardParams | None = None,
) -> tuple[Pipeline, list[FrameRecord]]:
    config = Config(lambdas=EVERY_FRAME if lambdas is None else lambdas, guard=guard or GuardParams())
    if pose_params is not None:
        config = config.replace(pose=pose_params)
    pipe = Pipeline(detector, pose, config)  # type: ignore[arg-type]
    records = [pipe.step(frame) for frame in sc.frames(seconds)]
    assert [r.index for r in records] == list(range(int(seconds * FPS))), "a record for every frame"
    json.dumps([r.to_dict() for r in records])  # and every record still serialises
    return pipe, records


def faults(records: list[FrameRecord], kind: str | None = None) -> list[dict]:
    return [f for r in records for f in r.faults if kind is None or f["kind"] == kind]


def ran(records: list[FrameRecord], module: str) -> list[int]:
    return [r.index for r in records if module in r.ran]


def assert_finite_tracks(records: list[FrameRecord]) -> None:
    for r in records:
        for t in r.tracks:
            assert all(math.isfinite(v) for v in t["xyxy"]), (r.index, t)


# -- error ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("module", ["detector", "pose"])
def test_a_raising_module_is_recorded_degraded_and_retried(module: str) -> None:
    sc = scene()
    det, pose = TruthDetector(sc), TruthPose(sc)
    injector = FaultInjector(det if module == "detector" else pose, "raise", calls={3})
    pipe, records = run(sc, injector if module == "detector" else det, injector if module == "pose" else pose)
    (fault,) = faults(records)
    frame = records[fault["frame"]]
    assert fault in frame.faults  # recorded on the frame it ran on (synchronous loop)
    assert fault["module"] == module and fault["kind"] == "error"
    assert fault["reason"] == (
        f"raised InjectedFault: injected fault: {module} raised on call 3; first failure, retry after 0.50 s"
    )
    assert fault["retry_at"] == pytest.approx(frame.t + 0.5)
    # degraded from the fault until the next accepted run, which comes once the backoff is over
    retry = next(i for i in ran(records, module) if i > frame.index)
    assert records[retry].t >= frame.t + 0.5 > records[retry - 1].t
    assert all(module in r.degraded for r in records[frame.index : retry])
    assert not any(r.degraded for r in records[retry:])
    summary = pipe.guards[module].summary()
    assert summary["total"] == 1 and summary["counts"]["error"] == 1
    assert summary["degraded_s"] == pytest.approx(records[retry].t - frame.t)
    assert summary["first"] == summary["last"] == fault and not summary["degraded_at_end"]
    assert_finite_tracks(records)


def test_backoff_doubles_in_stream_time_and_resets_on_success() -> None:
    sc = scene()
    det = FaultInjector(TruthDetector(sc, prior_ms=2.0), "raise", calls={2, 3, 4, 5})
    _, records = run(sc, det, None, seconds=9.0)
    errors = faults(records, "error")
    assert len(errors) == 4
    for k, fault in enumerate(errors):
        wait = 0.5 * 2**k
        assert fault["reason"].endswith(f"retry after {wait:.2f} s")
        t = records[fault["frame"]].t
        assert fault["retry_at"] == pytest.approx(t + wait)
        # the next run: the first frame at or after t + wait (the detector is wanted on every frame)
        expected = next(r.index for r in records if r.t >= t + wait)
        assert next(i for i in ran(records, "detector") if i > fault["frame"]) == expected
    assert "failure 4 in a row" in errors[-1]["reason"]
    # after the fifth call succeeds the backoff is reset: the detector runs on every frame again
    recovered = next(i for i in ran(records, "detector") if i > errors[-1]["frame"])
    assert ran(records, "detector")[-10:] == list(range(len(records) - 10, len(records)))
    assert not records[recovered].degraded and not records[-1].degraded


def test_backoff_is_capped() -> None:
    params = GuardParams(backoff_s=0.1, backoff_factor=3.0, backoff_max_s=0.5)
    assert [params.backoff(k) for k in range(1, 6)] == pytest.approx([0.1, 0.3, 0.5, 0.5, 0.5])
    assert params.backoff(10_000) == 0.5  # no overflow


def test_tracker_estimates_carry_the_state_while_the_detector_is_down() -> None:
    sc = scene(speed=30.0)
    det = FaultInjector(TruthDetector(sc), "raise", calls=range(30, 10_000))  # down from frame 29
    pipe, records = run(sc, det, TruthPose(sc), seconds=3.0)
    down = records[faults(records, "error")[0]["frame"]].index
    ids = {t["id"] for t in records[down].tracks}
    assert len(ids) == 2
    for r in records[down + 1 :]:
        assert r.degraded == ["detector"]
        assert {t["id"] for t in r.tracks} == ids, "no track dies while the detector is down"
        assert not any(t["measured"] for t in r.tracks)
    # the walking person's box is predicted on: close to the truth two seconds (60 px) later
    person = next(t for t in records[-1].tracks if t["class"] == "person")
    truth = sc.truth(records[-1].t).xyxy[0]
    assert np.abs(np.array(person["xyxy"]) - truth).max() < 3.0
    assert all(r.poses is not None and len(r.poses) == 1 for r in records)  # the person keeps a pose
    # retried at 0.5, 1, 2 s...: a handful of attempts, never one per frame
    assert 2 <= len(faults(records)) <= 4
    assert pipe.guards["detector"].summary()["degraded_at_end"]
    assert pipe.guards["detector"].summary()["degraded_s"] == pytest.approx(records[-1].t - records[down].t)


# -- timeout ------------------------------------------------------------------------------------------


def test_a_hung_call_is_abandoned_and_no_other_call_starts_until_it_returns() -> None:
    sc = scene()
    det = FaultInjector(TruthDetector(sc), "hang", calls={3}, hang_s=20.0)
    pipe = Pipeline(det, None, Config(lambdas=EVERY_FRAME, guard=GuardParams(timeout_s=0.1, backoff_s=0.1)))  # type: ignore[arg-type]
    frames = list(sc.frames(4.0))
    records: list[FrameRecord] = []
    try:
        for frame in frames[:40]:  # the backoff (0.1 s: 3 frames) is long over by frame 40
            records.append(pipe.step(frame))
        # the hung call still blocks (until released): the loop went on without waiting for it
        assert det.hanging == 1, "the loop never waits on a hung module"
        (fault,) = faults(records)
        assert fault["kind"] == "timeout" and fault["frame"] == 2
        found = re.fullmatch(
            r"no result after (\d+\.\d\d) s \(limit 0\.10 s\); call abandoned, result discarded when it returns; "
            r"first failure, retry after 0\.10 s",
            fault["reason"],
        )
        assert found and float(found.group(1)) >= 0.1, fault["reason"]  # waited its deadline, at least
        assert det.count == 3, "no second call while the hung one is in flight"
        assert ran(records, "detector")[-1] == 2 and all(r.degraded == ["detector"] for r in records[2:])
        assert not any(t["measured"] for r in records[2:] for t in r.tracks)  # the hung run never fused
        det.release()
        deadline = time.perf_counter() + 30.0  # a poll: ends as soon as it holds
        for frame in frames[40:]:
            records.append(pipe.step(frame))
            if "detector" in records[-1].ran or time.perf_counter() > deadline:
                break
            time.sleep(0.01)
    finally:
        det.release()
    assert "detector" in records[-1].ran and not records[-1].degraded
    assert det.count == 4
    assert pipe.guards["detector"].summary()["late_returns"] == 1
    assert [r.index for r in records] == list(range(len(records)))


def test_no_timeout_runs_the_call_in_the_loop_thread() -> None:
    import threading

    sc = scene()
    det = TruthDetector(sc)
    seen: list[str] = []
    inner = det._detect

    def spy(image):  # type: ignore[no-untyped-def]
        seen.append(threading.current_thread().name)
        return inner(image)

    det._detect = spy  # type: ignore[method-assign]
    run(sc, det, None, seconds=0.2, guard=GuardParams(timeout_s=None))
    assert set(seen) == {threading.current_thread().name}
    seen.clear()
    run(sc, det, None, seconds=0.2)
    assert set(seen) == {"heedful-guard-detector"}


# -- slow -------------------------------------------------------------------------------------------------


def test_a_slow_run_is_recorded_and_its_output_used() -> None:
    sc = scene()
    det = FaultInjector(TruthDetector(sc), "slow", calls={4}, slow_ms=150.0)  # cost fixed at 20 ms
    _, records = run(sc, det, None, seconds=1.0)
    (fault,) = faults(records)
    assert fault["kind"] == "slow" and fault["frame"] == 3
    assert re.fullmatch(
        r"took 1\d\d ms, \dx its 20 ms estimate \(slow above 100 ms\); output used", fault["reason"]
    )
    assert all(t["measured"] for t in records[3].tracks)  # fused
    assert not any(r.degraded for r in records)


# -- garbage -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "variant, kind, reason",
    [
        ("nan", "repaired", "dropped 1 of 2 boxes (1 NaN or infinite)"),
        ("inf", "repaired", "dropped 1 of 2 boxes (1 NaN or infinite)"),
        ("inverted", "repaired", "dropped 1 of 2 boxes (1 inverted)"),
        ("out_of_frame", "repaired", "clipped 1 box into the 160x120 frame"),
        ("wrong_shape", "invalid", "output rejected: boxes of shape (2, 5), expected (n, 4); first failure, retry after 0.50 s"),
        ("wrong_type", "invalid", "output rejected: expected Detections, got list; first failure, retry after 0.50 s"),
    ],
    ids=["nan", "inf", "inverted", "out_of_frame", "wrong_shape", "wrong_type"],
)  # fmt: skip
def test_detector_garbage_is_repaired_or_rejected(variant: str, kind: str, reason: str) -> None:
    sc = scene()
    det = FaultInjector(TruthDetector(sc), "garbage", calls={5}, garbage=variant)
    pipe, records = run(sc, det, None, seconds=2.0)
    (fault,) = faults(records)
    assert (fault["kind"], fault["reason"], fault["frame"]) == (kind, reason, 4)
    assert_finite_tracks(records)
    if variant != "out_of_frame":  # a clipped bogus box is a box the frame may hold: it may start a track
        assert all(len(r.tracks) == 2 for r in records), "no track lost or invented by the garbage"
    observed = sum(t["measured"] for t in records[4].tracks)
    if kind == "repaired":
        assert observed >= 1  # the good row is used
        assert not records[4].degraded
    else:
        assert observed == 0 and records[4].degraded == ["detector"]
    # the clipped box stays inside the frame
    for t in records[4].tracks:
        x1, y1, x2, y2 = t["xyxy"]
        assert -1 <= x1 and x2 <= W + 1 and -1 <= y1 and y2 <= H + 1
    assert pipe.guards["detector"].summary()["counts"][kind] == 1


@pytest.mark.parametrize(
    "variant, kind, reason",
    [
        ("nan", "repaired", "dropped 1 of 2 poses (1 NaN or infinite)"),
        ("inf", "repaired", "dropped 1 of 2 poses (1 NaN or infinite)"),
        ("out_of_frame", "repaired", "17 keypoints more than 10 frame sizes outside it set to not produced"),
        ("wrong_shape", "invalid", "output rejected: keypoints of shape (3, 17, 2), expected (2, 17, 2) for 2 crops"),
        ("wrong_layout", "invalid", "output rejected: keypoints in layout coco_wholebody133 (133 keypoints), expected coco17 (17 keypoints)"),
        ("wrong_type", "invalid", "output rejected: expected Poses, got NoneType"),
    ],
    ids=["nan", "inf", "out_of_frame", "wrong_shape", "wrong_layout", "wrong_type"],
)  # fmt: skip
def test_pose_garbage_is_repaired_or_rejected(variant: str, kind: str, reason: str) -> None:
    sc = scene(people=2)
    pose = FaultInjector(TruthPose(sc), "garbage", calls={1}, garbage=variant)
    # the people are posed on entry (frame 0, both at once: no cap on a run's crops) and then
    # only when stale
    lambdas = {"detector": 0.0}
    uncapped = PoseRewardParams(max_run_frames=None)
    pipe, records = run(sc, TruthDetector(sc), pose, seconds=1.5, lambdas=lambdas, pose_params=uncapped)
    (fault,) = faults(records)
    assert fault["kind"] == kind and fault["reason"].startswith(reason) and fault["frame"] == 0
    assert records[0].pose_targets == [1, 2]
    for r in records:
        assert r.poses is not None and np.isfinite(r.poses.xy).all()
        assert np.all((r.poses.confidence >= 0) & (r.poses.confidence <= 1))
    if kind == "repaired":
        kept = {int(i) for i in records[0].poses.track_id}  # type: ignore[union-attr]
        if variant == "out_of_frame":
            assert kept == {1, 2}
            assert (records[0].poses.confidence == 0).all(axis=1).sum() == 1  # type: ignore[union-attr]
        else:
            assert len(kept) == 1
            (dropped,) = {1, 2} - kept
            # the person whose pose was dropped is not left pending: posed again on the next frame
            assert records[1].pose_targets == [dropped] and "pose" in records[1].ran
    else:
        assert len(records[0].poses) == 0  # type: ignore[arg-type]
        retry = next(r for r in records[1:] if "pose" in r.ran)
        assert retry.t >= 0.5 and retry.pose_targets == [1, 2]
        assert all(r.degraded == ["pose"] for r in records[: retry.index])


# -- the live runtime and heedful run -----------------------------------------------------------------


def _array_source(sc: SyntheticScene, seconds: float, realtime: bool) -> ArraySource:
    images = [sc.render(i / FPS) for i in range(int(seconds * FPS))]
    return ArraySource(images, source_fps=FPS, realtime=realtime, name="synthetic")


def test_live_runtime_contains_errors_and_garbage_and_keeps_going() -> None:
    sc = scene(people=2)
    det = FaultInjector(SlowTruthDetector(sc, 5.0), "raise", rate=0.3, seed=2)
    pose = FaultInjector(SlowTruthPose(sc, 5.0), "garbage", rate=0.3, seed=3)
    pipe = Pipeline(det, pose, Config(lambdas=EVERY_FRAME))  # type: ignore[arg-type]
    runner = LiveRunner(pipe)
    frames = list(runner.frames(_array_source(sc, 2.0, realtime=True)))
    assert len(frames) + runner.stats.dropped == 60
    records = [f.record for f in frames]
    kinds = {(f["module"], f["kind"]) for f in faults(records)}
    assert ("detector", "error") in kinds and any(m == "pose" for m, _ in kinds)
    for name in ("detector", "pose"):
        counts = pipe.guards[name].summary()["counts"]
        assert sum(counts.values()) == sum(f["module"] == name for f in faults(records))
    assert_finite_tracks(records)
    assert len(records[-1].tracks) == 3


@pytest.mark.parametrize("device", ["separate", "shared"])
def test_live_runtime_abandons_a_hung_run_even_reading_as_fast_as_possible(device: str) -> None:
    sc = scene()
    det = FaultInjector(SlowTruthDetector(sc, 2.0), "hang", calls={3}, hang_s=20.0)
    pose = SlowTruthPose(sc, 2.0)
    config = Config(lambdas=EVERY_FRAME, guard=GuardParams(timeout_s=0.2))
    pipe = Pipeline(det, pose, config)  # type: ignore[arg-type]
    runner = LiveRunner(pipe, device=device)
    try:
        frames = list(runner.frames(_array_source(sc, 1.5, realtime=False)))
        # the hung run still blocks (until released): the loop went on without it
        assert det.hanging == 1, "the loop went on without the hung detector"
    finally:
        det.release()
    assert [f.index for f in frames] == list(range(45)), "nothing dropped, nothing stuck"
    records = [f.record for f in frames]
    (fault,) = faults(records)
    assert fault["kind"] == "timeout" and fault["module"] == "detector" and fault["frame"] == 2
    assert "limit 0.20 s" in fault["reason"]
    assert det.count == 3
    assert all(r.degraded == ["detector"] for r in records[fault["frame"] + 7 :])
    if device == "separate":  # the pose module carried on beside it
        assert sum("pose" in f.arrived for f in frames[10:]) > 0


def test_run_source_writes_faults_to_the_log_and_the_summary(tmp_path: Path) -> None:
    sc = scene()
    det = FaultInjector(SlowTruthDetector(sc, 2.0), "raise", calls={2, 5})
    pose = FaultInjector(SlowTruthPose(sc, 2.0), "garbage", calls={2}, garbage="wrong_layout")
    pipe = Pipeline(det, pose, Config(lambdas=EVERY_FRAME))  # type: ignore[arg-type]
    summary = run_source(pipe, _array_source(sc, 2.0, realtime=False), tmp_path, progress=False)
    lines = [json.loads(x) for x in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert [x["index"] for x in lines] == list(range(60))
    logged = [f for x in lines for f in x["faults"]]
    assert sorted((f["module"], f["kind"]) for f in logged) == [
        ("detector", "error"), ("detector", "error"), ("pose", "invalid"),
    ]  # fmt: skip
    on_disk = json.loads((tmp_path / "summary.json").read_text())["faults"]
    assert on_disk == summary["faults"]
    assert on_disk["detector"]["counts"] == {"error": 2, "timeout": 0, "invalid": 0, "repaired": 0, "slow": 0}
    assert on_disk["pose"]["counts"]["invalid"] == 1 and on_disk["pose"]["total"] == 1
    assert on_disk["detector"]["degraded_s"] > 0.5 and not on_disk["detector"]["degraded_at_end"]
    assert any(x["degraded"] == ["detector"] for x in lines)


def test_warm_up_faults_are_logged_and_the_stream_starts(caplog: pytest.LogCaptureFixture) -> None:
    sc = scene()
    det = FaultInjector(TruthDetector(sc), "raise", calls={1})
    pose = FaultInjector(TruthPose(sc), "hang", calls={1}, hang_s=20.0)
    pipe = Pipeline(det, pose, Config(guard=GuardParams(warmup_timeout_s=0.1)))  # type: ignore[arg-type]
    try:
        with caplog.at_level(logging.WARNING, logger="heedful.modules.guard"):
            warm_up(pipe, W, H)
        assert pose.hanging == 1  # the hung warm-up run was not waited for: it still blocks
        assert "detector failed its warm-up run: InjectedFault" in caplog.text
        assert "pose: no result from its warm-up run after 0.1 s" in caplog.text
        assert pipe.guards["pose"].hung and not pipe.guards["pose"].ready(0.0)
        assert pipe.guards["detector"].ready(0.0) and pipe.guards["detector"].summary()["total"] == 0
    finally:
        pose.release()
    deadline = time.perf_counter() + 30.0  # a poll: ends as soon as it holds
    while not pipe.guards["pose"].ready(0.0) and time.perf_counter() < deadline:
        time.sleep(0.01)
    assert pipe.guards["pose"].ready(0.0)


def test_guard_reports_a_module_that_cannot_be_checked() -> None:
    sc = scene()

    class Odd:
        """A pose module whose output breaks numpy conversion."""

        kind, name, backend, cost_ms = "pose", "pose", "odd", 1.0
        layout = TruthPose(sc).layout

        def __call__(self, frame: Frame, boxes: np.ndarray, ids: np.ndarray) -> object:
            poses = TruthPose(sc)(frame, boxes, ids)
            poses.xy = object()  # type: ignore[assignment]
            return poses

    guard = GuardedModule(Odd(), GuardParams(timeout_s=None))
    frame = next(iter(sc.frames(0.1)))
    attempt = guard.call(0.0, frame, np.array([[20.0, 20.0, 50.0, 90.0]]), np.array([1]))
    assert attempt.output is None
    assert attempt.faults[0]["kind"] == "invalid"
    assert attempt.faults[0]["reason"].startswith("output rejected: arrays that are not numbers (float()")


# -- configuration ---------------------------------------------------------------------------------------


def test_guard_parameters_come_from_the_config() -> None:
    config = config_from_dict(
        {"guard": {"timeout_s": 0.25, "backoff_s": 1, "slow_factor": 3, "warmup_timeout_s": None}}
    )
    assert config.guard == GuardParams(timeout_s=0.25, warmup_timeout_s=None, backoff_s=1.0, slow_factor=3.0)
    assert Pipeline(TruthDetector(scene()), None, config).guards["detector"].params == config.guard


@pytest.mark.parametrize(
    "data, words",
    [
        ({"timeout_s": -1}, ["guard", "timeout_s", "-1", "> 0"]),
        ({"timeout_s": "x"}, ["guard.timeout_s", "number", "'x'"]),
        ({"backoff_factor": 0.5}, ["backoff_factor", "0.5", ">= 1"]),
        ({"backoff_s": 5, "backoff_max_s": 1}, ["backoff_max_s", "1.0", "backoff_s", "5.0"]),
        ({"slow_min_ms": float("nan")}, ["slow_min_ms", "nan", ">= 0"]),
        ({"timeout": 1}, ["unknown field guard.timeout", "timeout_s"]),
    ],
)
def test_bad_guard_parameters_are_named(data: dict, words: list[str]) -> None:
    with pytest.raises(ConfigError) as err:
        config_from_dict({"guard": data})
    assert all(w in str(err.value) for w in words), str(err.value)


def test_staleness_and_guard_together() -> None:
    """A pose module that keeps failing: people keep their carried (estimated) poses; the
    staleness trigger only asks for retries, it never bypasses the backoff."""
    sc = scene()
    pose = FaultInjector(TruthPose(sc), "raise", calls=range(2, 10_000))
    # pose priced out: only the staleness trigger asks for its runs
    config = Config(lambdas={"detector": 0.0}, worth={"pose": 1e9}, pose=PoseRewardParams(max_age_s=0.2))
    pipe = Pipeline(TruthDetector(sc), pose, config)  # type: ignore[arg-type]
    records = [pipe.step(f) for f in sc.frames(4.0)]
    attempts = ran(records, "pose")
    assert attempts[:2] == [0, 7]  # on entry, then stale after 0.2 s: the first failure
    gaps = np.diff([records[i].t for i in attempts[1:]])  # then retried at +0.5, +1, +2 s, no sooner
    assert gaps == pytest.approx([0.5, 1.0, 2.0], abs=1.5 / FPS) and np.all(
        gaps >= np.array([0.5, 1.0, 2.0]) - 1e-9
    )
    assert all(len(r.poses) == 1 and bool(r.poses.estimated[0]) for r in records[1:])  # type: ignore[arg-type, union-attr]
