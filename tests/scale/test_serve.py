"""``heedful serve`` on a local Ray (heedful.scale.serve): stream actors that own their sources,
one device actor pricing them, streams added and removed while running, state over Ray Serve's
HTTP endpoint and from the command line. One Ray instance for the module (2 CPUs, usage
statistics off); slow (Ray and Serve take seconds to start), run in CI."""

from __future__ import annotations

import functools
import json
import socket
import time
import urllib.request
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

from heedful.cli import main
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose

pytestmark = pytest.mark.slow
pytest.importorskip("ray", reason="the ray extra (bash scripts/install-extras.sh ray)")


def _scene() -> SyntheticScene:
    return SyntheticScene(
        fps=20.0,
        actors=[
            Actor("person", (40, 100), (80, 200), velocity=(100, 0), class_id=0, color=(60, 160, 220)),
            Actor("cup", (330, 380), (30, 40), class_id=41, color=(220, 60, 60)),
        ],
    )


@pytest.fixture(scope="module")
def local_ray() -> object:
    from heedful.scale import init

    rt = init(num_cpus=2)
    yield rt
    rt.shutdown()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=60) as resp:
        return json.loads(resp.read())


def _wait(cond: Callable[[], bool], seconds: float = 120.0) -> None:
    end = time.monotonic() + seconds
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.2)


def test_serve_runs_streams_adds_and_removes_them(
    local_ray: object, tmp_path: Path, truth_clip: Callable[..., Path], capsys: pytest.CaptureFixture[str]
) -> None:
    from heedful.io.outdir import claim
    from heedful.scale.serve import StreamSpec, start, stop

    scene = _scene()
    # the long stream plays its 600 frames at 2 FPS in real time: 5 minutes, so that it is still
    # running when the short ones end however loaded the machine (the waits below give up sooner)
    short, long = truth_clip(scene, 1.5, "short.avi"), truth_clip(replace(scene, fps=2.0), 300.0, "long.avi")
    out = claim(tmp_path / "out", "streams")
    defaults = StreamSpec(
        source="", out=str(out), policy="heedful", config={"budget": {"device": {"share": 0.5}}}, realtime=True,
        detector_factory=functools.partial(TruthDetector, scene, prior_ms=10.0),
        pose_factory=functools.partial(TruthPose, scene, prior_ms=20.0),
    )  # fmt: skip
    port = _free_port()
    url = f"http://127.0.0.1:{port}/heedful"
    registry = start(defaults, [str(short), str(long)], budget_ms_per_s=500.0, port=port)
    try:
        state = _get(url)
        assert set(state["streams"]) == {"short", "long"} and state["device"]["budget_ms_per_s"] == 500.0
        _wait(lambda: _get(url)["streams"]["short"]["status"] == "finished")
        # added while running: from the command line, as a user would
        assert main(["serve", "--url", url, "--add", str(short)]) == 0
        assert "added stream short-2" in capsys.readouterr().out
        _wait(lambda: _get(url)["streams"]["short-2"]["status"] == "finished")
        assert main(["serve", "--url", url, "--status"]) == 0
        printed = capsys.readouterr().out
        assert "short: finished, " in printed and "long: running" in printed
        assert main(["serve", "--url", url, "--remove", "long"]) == 0  # stopped mid-file
        assert main(["serve", "--url", url, "--add", str(tmp_path / "missing.mp4")]) == 2
        assert "missing.mp4" in capsys.readouterr().err
        state = _get(url)
        assert state["streams"]["long"]["status"] == "interrupted"
        assert 0 < state["streams"]["long"]["frames"] < 600
        assert state["device"]["charged_ms"] > 0 and state["device"]["price"] > 0
    finally:
        final = stop(registry)
    for name in ("short", "short-2"):  # played in real time: what the loop had no time for dropped
        lines = (out / name / "frames.jsonl").read_text().splitlines()
        summary = json.loads((out / name / "summary.json").read_text())
        assert (
            summary["status"] == "finished"
            and len(lines) == summary["frames"] == final["streams"][name]["frames"]
        )
        assert summary["frames_processed"] + summary["frames_dropped"] == 30 and summary["frames"] > 0
    # the serve's folder names its streams: a rerun may replace them with --exist-ok only
    assert claim(out, "streams", exist_ok=True) == out and not (out / "short").exists()


def test_model_actors_make_every_streams_runs(
    local_ray: object, tmp_path: Path, truth_clip: Callable[..., Path]
) -> None:
    """``model_actors``: one worker actor per module, shared by the streams: every run of both
    streams is made there (its count is the streams' runs together)."""
    from heedful.io.outdir import claim
    from heedful.scale.serve import StreamSpec, start, stop

    scene = _scene()
    clip = truth_clip(scene, 1.0, "clip.avi")
    out = claim(tmp_path / "out", "streams")
    defaults = StreamSpec(
        source="", out=str(out), detector_factory=functools.partial(TruthDetector, scene, prior_ms=10.0),
        pose_factory=functools.partial(TruthPose, scene, prior_ms=20.0),
    )  # fmt: skip
    registry = start(defaults, [str(clip), str(clip)], port=_free_port(), model_actors=True, num_cpus=0.5)
    try:
        import ray

        _wait(lambda: ray.get(registry.all_done.remote()))
        state = ray.get(registry.state.remote())
    finally:
        stop(registry)
    streams = state["streams"]
    assert [s["status"] for s in streams.values()] == ["finished", "finished"]
    for module in ("detector", "pose"):
        made = sum(s["runs"].get(module, 0) for s in streams.values())
        assert made > 0 and state["workers"][module]["runs"] == made, (module, made, state["workers"])


def test_serve_client_without_a_serve_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--status", "--url", f"http://127.0.0.1:{_free_port()}/heedful"]) == 2
    assert "no heedful serve answers" in capsys.readouterr().err
    assert main(["serve", "--source", "x.mp4"]) == 2  # no --out


def test_serve_with_a_source_that_does_not_open_says_so(
    local_ray: object, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The command, as a user runs it: a missing file is named and the serve exits 2 (last in the
    module: the command shuts its Ray down on the way out)."""
    out = tmp_path / "out"
    code = main(
        ["serve", "--source", str(tmp_path / "missing.mp4"), "--out", str(out), "--port", str(_free_port())]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert "serve did not start" in err and "missing.mp4" in err
