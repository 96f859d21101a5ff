"""The live runtime's figures in bounded memory (heedful.runtime.live_stats.Sample)."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.runtime.live_stats import LiveStats, Sample


def test_a_short_run_is_exact() -> None:
    values = np.random.default_rng(0).exponential(10.0, 1000)
    s = Sample()
    for v in values:
        s.append(v)
    assert len(s) == 1000 and s.total == pytest.approx(values.sum())
    assert s.mean() == pytest.approx(values.mean())
    assert s.percentile(95) == pytest.approx(np.percentile(values, 95))
    assert Sample().mean() is None and Sample().percentile(50) is None


def test_a_long_run_keeps_a_bounded_uniform_sample() -> None:
    values = np.random.default_rng(1).exponential(10.0, 200_000)
    s = Sample(capacity=4096, seed=3)
    for v in values:
        s.append(v)
    assert len(s._kept) == 4096 and len(s) == 200_000
    assert s.mean() == pytest.approx(values.mean())  # exact, not sampled
    assert s.percentile(95) == pytest.approx(np.percentile(values, 95), rel=0.05)
    again = Sample(capacity=4096, seed=3)
    for v in values:
        again.append(v)
    assert again.percentile(95) == s.percentile(95), "seeded: a run's figures repeat"


def test_live_stats_summary_reads_the_samples() -> None:
    stats = LiveStats()
    stats.start()
    for ms in (10.0, 20.0, 30.0):
        stats.processed(ms)
        stats.ran("detector", ms, ms / 1000.0)
    stats.stop()
    summary = stats.summary(["detector"])
    assert summary["latency_ms_mean"] == pytest.approx(20.0)
    assert summary["modules"]["detector"]["inference_ms_mean"] == pytest.approx(20.0)
    assert stats.modules["detector"].ms_per_item == pytest.approx(20.0)
