"""Several streams on one simulated device (heedful.bench.multistream, docs/scale.md): the mix, the
device shared by the streams' clocks, the one price on device time, the turns of round robin and
``heedful bench --streams N`` end to end, on synthetic clips whose truth is known."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from stream_traces import PROFILE, SECONDS, one_world_two_rates, two_traces

import heedful.bench.command as command
from heedful.bench.multistream import STREAM_POLICIES, StreamMix, mix
from heedful.bench.trace import Trace
from heedful.cli import main
from heedful.scheduler import BudgetController, SharedBudget


@pytest.fixture(scope="module")
def traces(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Trace]:
    return two_traces(tmp_path_factory)


def _intervals(frames: list, module: str | None = None) -> list[tuple[float, float]]:
    """(start, finish) on the device of every run of the stream's frames (the stream starting at 0)."""
    out = []
    for f in frames:
        for m, ms in f.run_ms.items():
            if module in (None, m):
                finish = f.t + f.run_latency_ms[m] / 1000.0
                out.append((finish - ms / 1000.0, finish))
    return out


def test_mix_plays_each_clip_for_one_duration_and_spreads_repeats(traces: dict[str, Trace]) -> None:
    one = mix(traces, 2)
    assert [(s.name, s.start, s.frames) for s in one] == [("busy", 0, 80), ("still", 0, 80)]
    five = mix(traces, 5)  # busy x3, still x2: every stream half the shortest clip, 40 frames
    assert [s.name for s in five] == ["busy#0", "still#0", "busy#1", "still#1", "busy#2"]
    assert all(s.frames == 40 for s in five)
    assert [s.start for s in five if s.clip == "busy"] == [0, 20, 40]  # spread over the 80
    assert [s.start for s in five if s.clip == "still"] == [0, 40]
    with pytest.raises(ValueError, match="--streams must be >= 1"):
        mix(traces, 0)


def test_the_streams_share_one_device(traces: dict[str, Trace]) -> None:
    """Every module of both streams re-runs whenever it is free (parallel): on one device their runs
    never overlap, and some wait behind the other stream's (the queue shows in their latency)."""
    mixed = StreamMix(mix(traces, 2), traces, PROFILE, 1.0)
    frames = mixed.replay("parallel")
    runs = sorted(_intervals(frames[0]) + _intervals(frames[1]))
    assert len(runs) > 100
    assert all(b[0] >= a[1] - 1e-9 for a, b in zip(runs, runs[1:]))  # one run at a time
    waits = [f.run_latency_ms[m] - f.run_ms[m] for stream in frames for f in stream for m in f.run_ms]
    assert max(waits) > PROFILE.detector  # a run queued behind another stream's


def test_a_shared_budget_is_one_controller_on_the_summed_compute() -> None:
    """Members charge what their streams started; the price steps on the device's clock exactly as
    one controller fed the sum would."""
    shared = SharedBudget(300.0)
    alone = BudgetController(target_ms_per_s=300.0, lam=1.0)
    a, b = shared.member(), shared.member()
    rng = np.random.default_rng(0)
    shared.advance(0.0)
    prices = []
    for k in range(1, 200):
        ms_a, ms_b = float(rng.uniform(0, 20)), float(rng.uniform(0, 5)) * (k > 100)
        assert a.update(0.02, ms_a) == shared.price  # a member reads the one price
        b.update(0.02, ms_b)
        shared.advance(k * 0.02)
        assert shared.price == pytest.approx(alone.update(0.02, ms_a + ms_b), rel=1e-12)
        prices.append(shared.price)
    assert prices[-1] > prices[99]  # the second stream's compute raised the one price


def test_the_shared_price_gives_device_time_to_the_stream_that_needs_it(traces: dict[str, Trace]) -> None:
    """One price on device time across streams: the busy stream gets a larger share of the device
    than the equal split gives it, and the total spent stays the budget's (within 10 % of the
    independent streams' total)."""
    mixed = StreamMix(mix(traces, 2), traces, PROFILE, 0.3)
    shared, independent = mixed.run("shared"), mixed.run("independent")

    def busy_share(result: dict) -> float:
        per = result["per_stream"]
        return per["busy"]["compute_ms_per_s"] / (
            per["busy"]["compute_ms_per_s"] + per["still"]["compute_ms_per_s"]
        )

    assert busy_share(shared) > busy_share(independent) + 0.05, (busy_share(shared), busy_share(independent))
    assert shared["compute_ms_per_s"] == pytest.approx(independent["compute_ms_per_s"], rel=0.10)
    assert shared["stream_ap_mean"] >= independent["stream_ap_mean"] - 0.01


def test_the_shared_price_values_a_stream_per_second_not_per_frame(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """The same world filmed at 30 and at 10 FPS on one device: a stream's accuracy is a mean over
    its frames, so a frame of the 10 FPS stream holds three of the other's. Weighted by their
    frame periods (policy.HeedfulPolicy._value_scale) the two get about the same device time and
    the same accuracy; valued per frame, the 30 FPS stream took most of the device."""
    traces = one_world_two_rates(tmp_path_factory)
    result = StreamMix(mix(traces, 2), traces, PROFILE, 0.3).run("shared")
    fast, slow = result["per_stream"]["busy30"], result["per_stream"]["busy10"]
    share = fast["compute_ms_per_s"] / (fast["compute_ms_per_s"] + slow["compute_ms_per_s"])
    assert 0.35 < share < 0.65, (fast["compute_ms_per_s"], slow["compute_ms_per_s"])
    assert abs(fast["stream_ap"] - slow["stream_ap"]) < 0.1, (fast["stream_ap"], slow["stream_ap"])


def test_round_robin_takes_turns(traces: dict[str, Trace]) -> None:
    """round-robin: the detector starts alternate between the streams, paced by the budget."""
    mixed = StreamMix(mix(traces, 2), traces, PROFILE, 0.3)
    frames = mixed.replay("round-robin")
    starts = sorted((f.t, j) for j, stream in enumerate(frames) for f in stream if "detector" in f.started)
    order = [j for _, j in starts]
    assert len(order) > 10 and all(a != b for a, b in zip(order, order[1:]))
    device = sum(ms for stream in frames for f in stream for ms in f.run_ms.values()) / SECONDS
    assert device <= 1.1 * 300.0


def test_bench_streams_end_to_end(
    traces: dict[str, Trace], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``heedful bench --source A --source B --streams 3``: the streams section of the interface,
    every policy with its figures, and results.md; bad arguments exit 2 before any work."""
    by_stem = {Path(t.meta["clip"]["path"]).stem: t for t in traces.values()}
    monkeypatch.setattr(command, "cached_trace", lambda cache, src, *a, **k: by_stem[Path(src).stem])
    monkeypatch.setattr(command, "_pose_factory", lambda name: None)
    sources = [str(t.meta["clip"]["path"]) for t in traces.values()]
    args = ["bench", *(x for s in sources for x in ("--source", s)), "--quiet", "--seeds", "1"]
    out = tmp_path / "streams"
    assert main([*args, "--out", str(out), "--streams", "3", "--budget", "40%"]) == 0
    section = json.loads((out / "results.json").read_text())["streams"]
    assert section["streams"] == 3 and section["budget_ms_per_s"] == pytest.approx(400.0)
    assert set(section["policies"]) == set(STREAM_POLICIES)
    for result in section["policies"].values():
        for key in ("stream_ap_mean", "stream_pose_ap_mean", "stream_ap_worst", "latency_ms_p95_worst"):
            assert isinstance(result[key], float), key
        assert result["total_ms_per_s"] > 0 and len(result["per_stream"]) == 3
    assert section["policies"]["shared"]["comparable"] is True
    assert section["policies"]["parallel"]["total_ms_per_s"] > section["policies"]["shared"]["total_ms_per_s"]
    assert "| shared |" in (out / "results.md").read_text()
    for bad in (["--streams", "0"], ["--streams", "2", "--policies", "heedful"], ["--budget", "40%"]):
        assert main([*args, "--out", str(tmp_path / "bad"), *bad]) == 2
    assert not (tmp_path / "bad" / "results.json").exists()
