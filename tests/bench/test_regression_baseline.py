"""The benchmark's regression baseline: a fresh run must not do worse than the committed figures."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from heedful.bench.baseline import CLIPS, POLICIES, TOLERANCES, regressions, run_baseline

BASELINE = Path(__file__).resolve().parents[2] / "docs" / "results" / "baseline.json"


def _figures(**override: float) -> dict:
    metrics = {
        "stream_box_iou": 0.80,
        "stream_pose_oks": 0.60,
        "stream_box_miss_rate": 0.10,
        "compute_ms_per_s": 200.0,
        "latency_ms": 40.0,
        "activation_recall": {"detector": 0.9, "pose": 0.5},
        "keyframe_accuracy": {"detector": 0.95, "pose": None},
    }
    metrics.update(override)
    return {"clips": {"clip": {"heedful": metrics}}}


def test_no_regression_against_itself_or_a_better_run() -> None:
    base = _figures()
    assert regressions(base, base) == []
    better = _figures(stream_box_iou=0.9, compute_ms_per_s=100.0, stream_box_miss_rate=0.0)
    assert regressions(better, base) == []


def test_worse_beyond_tolerance_is_named() -> None:
    base = _figures()
    # within tolerance: OKS -0.01 (tol 0.02), compute +9% (tol 10%)
    assert regressions(_figures(stream_pose_oks=0.59, compute_ms_per_s=218.0), base) == []
    worse = _figures(stream_pose_oks=0.55, compute_ms_per_s=230.0)
    found = regressions(worse, base)
    assert any(line.startswith("clip/heedful/stream_pose_oks: 0.55") for line in found)
    assert any(line.startswith("clip/heedful/compute_ms_per_s: 230") for line in found)
    assert len(found) == 2


def test_per_module_metrics_and_missing_figures() -> None:
    base = _figures()
    fresh = copy.deepcopy(base)
    fresh["clips"]["clip"]["heedful"]["activation_recall"] = {"detector": 0.8}
    fresh["clips"]["clip"]["heedful"]["keyframe_accuracy"] = {"detector": 0.95, "pose": 0.1}
    found = regressions(fresh, base)
    assert "clip/heedful/activation_recall.detector: 0.8 against the baseline's 0.9 (tolerance 0.05)" in found
    assert "clip/heedful/activation_recall.pose: baseline 0.5, fresh run has none" in found
    assert len(found) == 2  # the baseline's undefined pose keyframe accuracy binds nothing
    assert regressions({"clips": {}}, base) == ["clip/heedful: missing from the fresh run"]


def test_committed_baseline_covers_the_slice() -> None:
    base = json.loads(BASELINE.read_text())
    assert set(base["clips"]) == {Path(name).stem for name in CLIPS}
    for policies in base["clips"].values():
        assert set(policies) == set(POLICIES)
        for metrics in policies.values():
            assert set(metrics) == set(TOLERANCES)


@pytest.mark.slow
def test_fresh_run_is_no_worse_than_the_committed_baseline(shared_data: Path, tmp_path: Path) -> None:
    fresh = run_baseline(shared_data / "clips", tmp_path / "traces")
    found = regressions(fresh, json.loads(BASELINE.read_text()))
    assert not found, "regressions against docs/results/baseline.json:\n" + "\n".join(found)
