"""``heedful profile`` writes a cost profile that ``heedful bench --costs`` reads back."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from heedful.bench.costs import load_profile
from heedful.modules.profile import profile_modules


@pytest.mark.slow
def test_profile_is_a_bench_cost_profile(shared_data: Path, tmp_path: Path) -> None:
    clip = shared_data / "clips" / "seated-webcam.mp4"  # a person on every frame: pose crops to time
    out = profile_modules("mediapipe", "body", None, str(clip), frames=4)
    costs = out["costs_ms"]
    assert set(costs) == {"detector", "pose", "loop", "flow", "jitter"}
    assert costs["detector"] == pytest.approx(out["modules"]["detector"]["ms_median"])
    assert costs["pose"] == pytest.approx(out["modules"]["pose"]["ms_median"])
    assert costs["loop"] > 0 and costs["flow"] > 0 and 0 <= costs["jitter"] <= 1
    path = tmp_path / "profile.json"
    path.write_text(json.dumps(out))
    profile = load_profile(str(path))
    assert (profile.detector, profile.pose, profile.loop) == (costs["detector"], costs["pose"], costs["loop"])
    assert profile.flow == costs["flow"]


@pytest.mark.slow
def test_heedful_run_takes_the_profile_as_costs(shared_data: Path, tmp_path: Path) -> None:
    """docs/streaming.md: a profile's file is a --costs file (its loop and jitter are the
    benchmark's, not a module's)."""
    from heedful.cli import main
    from heedful.io.sinks import read_jsonl

    clip = shared_data / "clips" / "seated-webcam.mp4"
    out = profile_modules("mediapipe", "body", None, str(clip), frames=4)
    assert out["warnings"] == []
    out["costs_ms"].update(detector=12.5, pose=33.0)  # fixed numbers the run must show
    path = tmp_path / "profile.json"
    path.write_text(json.dumps(out))
    args = ["run", "--source", str(clip), "--out", str(tmp_path / "o"), "--quiet", "--max-frames", "5"]
    args += ["--detector", "mediapipe", "--pose", "body", "--costs", str(path), "--log", "full"]
    assert main(args) == 0
    first = read_jsonl(tmp_path / "o" / "frames.jsonl")[0]
    assert first["decisions"]["detector"]["cost_ms"] == 12.5


@pytest.mark.slow
def test_profile_warns_when_a_module_never_ran(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """No person in the frames profiled: pose never runs, and the profile says so (it used to
    report 'runs: 0' and no pose cost without a word)."""
    import cv2
    import numpy as np

    from heedful.cli import main

    clip = tmp_path / "empty.avi"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (160, 120))
    for _ in range(8):
        writer.write(np.full((120, 160, 3), 90, np.uint8))
    writer.release()
    assert (
        main(["profile", "--detector", "mediapipe", "--pose", "body", "--source", str(clip), "--frames", "4"])
        == 0
    )
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert "pose" not in report["costs_ms"] and any("pose never ran" in w for w in report["warnings"])
    assert "heedful: warning: pose never ran" in captured.err
