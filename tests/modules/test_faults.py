"""The fault injector shipped with heedful (heedful.modules.faults) and ``heedful run --inject-fault``."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from heedful.cli import main
from heedful.config import Config
from heedful.layouts import COCO17
from heedful.modules.faults import GARBAGE, FaultInjector, InjectedFault, parse_fault_spec
from heedful.modules.validate import check_detections, check_poses
from heedful.pipeline import Pipeline
from heedful.runtime.live import LiveRunner
from heedful.synthetic import Actor, SlowTruthDetector, SyntheticScene, TruthDetector, TruthPose
from heedful.types import Detections

W, H = 160, 120


def scene() -> SyntheticScene:
    return SyntheticScene(
        W, H, 30.0, [Actor("person", (20, 20), (30, 70), (20.0, 0.0)), Actor("person", (100, 30), (30, 70))]
    )


def frame(sc: SyntheticScene):  # type: ignore[no-untyped-def]
    return next(iter(sc.frames(0.1)))


BOXES = np.array([[20.0, 20.0, 50.0, 90.0], [100.0, 30.0, 130.0, 100.0]])


def test_the_injector_stands_in_for_the_module() -> None:
    det = TruthDetector(scene(), prior_ms=12.0)
    inj = FaultInjector(det, "raise", rate=0.0)
    assert inj.cost is det.cost and inj.cost_ms == 12.0 and inj.kind == "detector"
    assert inj.backend == "synthetic:truth" and inj.name == "detector"
    assert "FaultInjector(synthetic:truth, kind='raise', rate=0.0, seed=0)" == repr(inj)
    out = inj(frame(det.scene))
    assert isinstance(out, Detections) and len(out) == 2 and inj.count == 1 and inj.injected == 0
    pose = FaultInjector(TruthPose(det.scene), "slow", rate=0.0)
    assert pose.layout is COCO17 and len(pose(frame(det.scene), BOXES, np.array([1, 2]))) == 2


def test_seeded_rate_picks_the_same_calls_every_time() -> None:
    sc = scene()
    f = frame(sc)

    def failing(seed: int, rate: float) -> list[int]:
        inj = FaultInjector(TruthDetector(sc), "raise", rate=rate, seed=seed)
        failed = []
        for call in range(1, 1001):
            try:
                inj(f)
            except InjectedFault as exc:
                assert str(exc) == f"injected fault: detector raised on call {call}"
                failed.append(call)
        assert inj.injected == len(failed) and [c for c, _, _ in inj.log] == failed
        return failed

    a = failing(0, 0.2)
    assert a == failing(0, 0.2) and a != failing(1, 0.2)
    assert 150 <= len(a) <= 250
    assert failing(0, 0.0) == [] and len(failing(0, 1.0)) == 1000


def test_explicit_calls_fail_and_no_others() -> None:
    inj = FaultInjector(TruthDetector(scene()), "raise", calls={2, 4})
    f = frame(inj.scene)
    results = []
    for _ in range(5):
        try:
            inj(f)
            results.append("ok")
        except InjectedFault:
            results.append("fault")
    assert results == ["ok", "fault", "ok", "fault", "ok"]


@pytest.mark.parametrize(
    "variant, verdict",
    [
        ("nan", "dropped 1 of 2 boxes (1 NaN or infinite)"),
        ("inf", "dropped 1 of 2 boxes (1 NaN or infinite)"),
        ("out_of_frame", "clipped 1 box into the 160x120 frame"),
        ("inverted", "dropped 1 of 2 boxes (1 inverted)"),
        ("wrong_shape", "boxes of shape (2, 5), expected (n, 4)"),
        ("wrong_type", "expected Detections, got list"),
    ],
)
def test_each_detector_garbage_is_what_the_validator_flags(variant: str, verdict: str) -> None:
    sc = scene()
    inj = FaultInjector(TruthDetector(sc), "garbage", calls={1}, garbage=variant)
    out = inj(frame(sc))
    assert check_detections(out, W, H).reason == verdict
    assert inj.log == [(1, "garbage", variant)]


@pytest.mark.parametrize(
    "variant, verdict",
    [
        ("nan", "dropped 1 of 2 poses (1 NaN or infinite)"),
        ("inf", "dropped 1 of 2 poses (1 NaN or infinite)"),
        ("out_of_frame", "17 keypoints more than 10 frame sizes outside it set to not produced"),
        ("wrong_shape", "keypoints of shape (3, 17, 2), expected (2, 17, 2) for 2 crops"),
        (
            "wrong_layout",
            "keypoints in layout coco_wholebody133 (133 keypoints), expected coco17 (17 keypoints)",
        ),
        ("wrong_type", "expected Poses, got NoneType"),
    ],
)
def test_each_pose_garbage_is_what_the_validator_flags(variant: str, verdict: str) -> None:
    sc = scene()
    inj = FaultInjector(TruthPose(sc), "garbage", calls={1}, garbage=variant)
    out = inj(frame(sc), BOXES, np.array([1, 2]))
    assert check_poses(out, COCO17, 2, W, H).reason == verdict


def test_garbage_on_an_empty_output_is_still_garbage() -> None:
    empty = SyntheticScene(W, H, 30.0, [])
    for variant in ("nan", "inf", "inverted"):
        out = FaultInjector(TruthDetector(empty), "garbage", calls={1}, garbage=variant)(frame(empty))
        assert check_detections(out, W, H).rejected
    out = FaultInjector(TruthDetector(empty), "garbage", calls={1}, garbage="out_of_frame")(frame(empty))
    assert check_detections(out, W, H).repaired


def test_any_garbage_draws_every_variant_of_the_module() -> None:
    sc = scene()
    det = FaultInjector(TruthDetector(sc), "garbage", rate=1.0)
    pose = FaultInjector(TruthPose(sc), "garbage", rate=1.0)
    for _ in range(200):
        det(frame(sc))
        pose(frame(sc), BOXES, np.array([1, 2]))
    assert {v for _, _, v in det.log} == set(GARBAGE) - {"wrong_layout"}
    assert {v for _, _, v in pose.log} == set(GARBAGE) - {"inverted"}


def test_a_hang_ends_on_release_and_returns_the_real_output() -> None:
    sc = scene()
    inj = FaultInjector(TruthDetector(sc), "hang", calls={1}, hang_s=30.0)
    out: list[object] = []
    worker = threading.Thread(target=lambda: out.append(inj(frame(sc))))
    worker.start()
    while inj.hanging == 0 and worker.is_alive():
        time.sleep(0.01)
    assert inj.hanging == 1 and worker.is_alive() and not out
    inj.release()
    worker.join()
    assert inj.hanging == 0 and isinstance(out[0], Detections) and len(out[0]) == 2
    short = FaultInjector(TruthDetector(sc), "hang", calls={1}, hang_s=0.05)
    start = time.perf_counter()
    assert len(short(frame(sc))) == 2 and short.hanging == 0  # ends by itself, unreleased
    assert time.perf_counter() - start >= 0.05  # after its hang (a lower bound from the wait)


def test_slow_takes_ten_times_the_cost_estimate_by_default() -> None:
    sc = scene()
    det = FaultInjector(TruthDetector(sc, prior_ms=10.0), "slow", calls={1})
    start = time.perf_counter()
    assert len(det(frame(sc))) == 2
    assert time.perf_counter() - start >= 0.1
    pose = FaultInjector(TruthPose(sc, prior_ms=10.0), "slow", calls={1})  # per crop: 2 x 100 ms
    start = time.perf_counter()
    pose(frame(sc), BOXES, np.array([1, 2]))
    assert time.perf_counter() - start >= 0.2


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"kind": "explode"}, ["fault kind", "raise, hang, slow, garbage", "'explode'"]),
        ({"kind": "raise", "rate": 1.5}, ["rate", "[0, 1]", "1.5"]),
        ({"kind": "garbage", "garbage": "purple"}, ["garbage", "'purple'", "wrong_layout"]),
        ({"kind": "hang", "hang_s": 0}, ["hang_s", "> 0"]),
        ({"kind": "garbage", "garbage": "wrong_layout"}, ["'wrong_layout' does not apply to a detector"]),
    ],
)
def test_bad_settings_are_named(kwargs: dict, words: list[str]) -> None:
    with pytest.raises(ValueError) as err:
        FaultInjector(TruthDetector(scene()), **kwargs)
    assert all(w in str(err.value) for w in words), str(err.value)
    with pytest.raises(ValueError, match="'inverted' does not apply to a pose"):
        FaultInjector(TruthPose(scene()), "garbage", garbage="inverted")
    with pytest.raises(ValueError, match="wraps a detector or pose module"):
        FaultInjector(object(), "raise")


@pytest.mark.parametrize(
    "spec, expected",
    [
        ("detector:raise", ("detector", {"kind": "raise"})),
        ("detector:raise:0.2", ("detector", {"kind": "raise", "rate": 0.2})),
        ("pose:garbage:0.1:nan", ("pose", {"kind": "garbage", "rate": 0.1, "garbage": "nan"})),
        ("pose:hang:1", ("pose", {"kind": "hang", "rate": 1.0})),
    ],
)
def test_fault_specs_parse(spec: str, expected: tuple) -> None:
    assert parse_fault_spec(spec) == expected


@pytest.mark.parametrize(
    "spec, words",
    [
        ("detector", ["MODULE:KIND[:RATE[:GARBAGE]]"]),
        ("lidar:raise", ["module must be detector or pose", "'lidar'"]),
        ("detector:melt", ["fault kind", "'melt'"]),
        ("detector:raise:often", ["rate must be a number", "'often'"]),
        ("detector:raise:2", ["rate", "[0, 1]"]),
        ("detector:raise:0.1:nan", ["only garbage takes a variant"]),
        ("detector:garbage:0.1:wrong_layout", ["does not apply to the detector"]),
    ],
)
def test_bad_fault_specs_are_named(spec: str, words: list[str]) -> None:
    with pytest.raises(ValueError) as err:
        parse_fault_spec(spec)
    assert str(err.value).startswith(f"--inject-fault {spec!r}") and all(w in str(err.value) for w in words)


def test_injected_faults_reach_a_module_in_a_child_process() -> None:
    """A module holding the GIL runs in a child process (RemoteModule); the injector goes with it."""
    sc = scene()
    det = FaultInjector(SlowTruthDetector(sc, 5.0, spin=True), "raise", calls={2, 3})
    assert det.releases_gil is False and det.spawn_factory() is not None
    assert FaultInjector(TruthDetector(sc), "raise").spawn_factory() is None
    pipe = Pipeline(det, None, Config(lambdas={"detector": 0.0}))  # type: ignore[arg-type]
    runner = LiveRunner(pipe)
    images = [sc.render(i / 30) for i in range(45)]
    from heedful.io.frame_source import ArraySource

    frames = list(runner.frames(ArraySource(images, source_fps=30.0)))
    assert [f.index for f in frames] == list(range(45))
    errors = [f for fr in frames for f in fr.record.faults]
    assert [e["kind"] for e in errors] == ["error", "error"]
    assert errors[0]["reason"].startswith(
        "raised RuntimeError: synthetic:truth failed in its worker process:"
    )
    assert pipe.guards["detector"].summary()["counts"]["error"] == 2


# -- the command line ---------------------------------------------------------------------------------


def test_a_bad_inject_fault_flag_fails_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code = main(["run", "--source", "missing.mp4", "--out", str(out), "--inject-fault", "detector:melt:0.1"])
    assert code == 2
    assert "--inject-fault 'detector:melt:0.1': fault kind must be one of raise, hang, slow, garbage" in (
        capsys.readouterr().err
    )
    assert not out.exists()


def test_heedful_run_injects_faults_and_reports_them(
    tmp_path: Path, shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    clip = shared_data / "clips" / "one-by-one-person.mp4"
    out = tmp_path / "out"
    args = ["run", "--source", str(clip), "--out", str(out), "--detector", "yolox", "--pose", "none",
            "--max-frames", "60", "--costs", "detector=18", "--quiet", "--lambda-detector", "0",
            "--inject-fault", "detector:raise:0.3", "--inject-fault", "detector:garbage:0.3:wrong_shape"]  # fmt: skip
    assert main(args) == 0
    printed = capsys.readouterr().out
    lines = [json.loads(x) for x in (out / "frames.jsonl").read_text().splitlines()]
    assert [x["index"] for x in lines] == list(range(60))
    logged = [f for x in lines for f in x["faults"]]
    summary = json.loads((out / "summary.json").read_text())
    counts = summary["faults"]["detector"]["counts"]
    assert counts["error"] >= 1 and counts["invalid"] >= 1
    assert sum(counts.values()) == len(logged)
    assert "heedful: module faults: detector" in printed and "degraded" in printed
    assert any(x["degraded"] == ["detector"] for x in lines)
