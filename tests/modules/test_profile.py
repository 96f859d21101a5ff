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
    assert set(costs) == {"detector", "pose", "loop", "jitter"}
    assert costs["detector"] == pytest.approx(out["modules"]["detector"]["ms_median"])
    assert costs["pose"] == pytest.approx(out["modules"]["pose"]["ms_median"])
    assert costs["loop"] > 0 and 0 <= costs["jitter"] <= 1
    path = tmp_path / "profile.json"
    path.write_text(json.dumps(out))
    profile = load_profile(str(path))
    assert (profile.detector, profile.pose, profile.loop) == (costs["detector"], costs["pose"], costs["loop"])
