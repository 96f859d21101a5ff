"""One error boundary per command (issue 17, cases 3-5): hostile input ends in one message and
exit 2, before any work; the unexpected in a short message, its traceback in a file, exit 1."""

from __future__ import annotations

import errno
import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from heedful.cli import main
from heedful.synthetic import Actor, SyntheticScene

CONFIGS = {
    "alias-bomb.yaml": 'a: &a ["x","x","x","x","x","x","x","x","x"]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\n',
    "tag.yaml": 'variant: !!python/object/apply:os.system ["echo pwned"]\n',
    "syntax.yaml": "variant: [heedful\n  pose: x\n",
    "syntax.toml": 'variant = "heedful\n',
    "shar.yaml": "budget: {pose: {shar: 0.3}}\n",
    "lots.yaml": 'budget: {pose: {share: "lots"}}\n',
    "inf.yaml": "budget: {device: {ms_per_s: .inf}}\n",
    "misses.yaml": "tracker: {max_misses: 1.0e+26}\n",
    "unknown-module.yaml": "worth: {depth: 3}\n",
    "list.yaml": "[]\n",
}
WHY = {
    "alias-bomb.yaml": "anchors or aliases",
    "tag.yaml": "YAML tag",
    "syntax.yaml": "not valid YAML (line 2",
    "syntax.toml": "not valid TOML",
    "shar.yaml": "unknown field 'shar'",
    "lots.yaml": "must be a number",
    "inf.yaml": "finite",
    "misses.yaml": "must be an integer",
    "unknown-module.yaml": "unknown module 'depth'",
    "list.yaml": "must hold a table",
}


@pytest.fixture
def clip(truth_clip: Callable[..., Path]) -> Path:
    return truth_clip(SyntheticScene(actors=[Actor("person", (200, 100), (120, 300), class_id=0)]), 0.5)


def _refused(capsys: pytest.CaptureFixture, code: int, why: str) -> None:
    err = capsys.readouterr().err
    assert code == 2, err
    assert why in err and "Traceback" not in err, err


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_a_hostile_config_is_one_message(
    name: str, clip: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    config = tmp_path / name
    config.write_text(CONFIGS[name])
    out = tmp_path / "out"
    code = main(["run", "--source", str(clip), "--out", str(out), "--config", str(config), "--quiet"])
    _refused(capsys, code, WHY[name])
    assert not out.exists()  # refused before --out was touched


def test_a_config_that_is_not_utf8_or_too_big(
    clip: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    latin = tmp_path / "latin.yaml"
    latin.write_bytes(b'variant: "h\xe9\xff"\n')
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * 400_000 + "\nvariant: heedful\n")
    for path, why in ((latin, "not UTF-8"), (big, "at most")):
        code = main(["run", "--source", str(clip), "--out", str(tmp_path / "o"), "--config", str(path)])
        _refused(capsys, code, why)


def test_bad_numbers_on_the_command_line(clip: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    for flag, value in (("--fps", "0"), ("--fps", "nan"), ("--fps", "inf"), ("--max-frames", "0")):
        with pytest.raises(SystemExit) as exit_info:
            main(["run", "--source", str(clip), "--out", str(tmp_path / "o"), flag, value])
        assert exit_info.value.code == 2 and flag in capsys.readouterr().err
    code = main(
        ["run", "--source", str(clip), "--out", str(tmp_path / "o"), "--costs", str(tmp_path / "no.json")]
    )
    _refused(capsys, code, "no such file")
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    code = main(["run", "--source", str(clip), "--out", str(tmp_path / "o"), "--costs", str(listed)])
    _refused(capsys, code, "must hold a table")
    assert not (tmp_path / "o").exists()


def test_sources_opencv_must_not_see(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)  # OpenCV would block on it forever
    code = main(["run", "--source", str(fifo), "--out", str(tmp_path / "o")])
    _refused(capsys, code, "not a regular file")
    odd = Path(os.fsdecode(bytes(tmp_path) + b"/clip-\xff.avi"))  # not UTF-8: OpenCV crashed on it
    odd.write_bytes(b"x" * 100)
    code = main(["run", "--source", str(odd), "--out", str(tmp_path / "o")])
    _refused(capsys, code, "not valid UTF-8")
    code = main(["profile", "--source", str(tmp_path / "missing.mp4"), "--detector", "mediapipe"])
    _refused(capsys, code, "not found")


def test_bench_costs_holding_a_list(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    costs = tmp_path / "costs.json"
    costs.write_text("[21, 76]")
    clip = tmp_path / "c.avi"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    writer.write(np.zeros((24, 32, 3), np.uint8))
    writer.release()
    code = main(["bench", "--source", str(clip), "--out", str(tmp_path / "o"), "--costs", str(costs)])
    assert code == 2 and "Traceback" not in capsys.readouterr().err


def test_the_unexpected_is_a_short_message_and_a_traceback_file(
    clip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    import heedful.runtime.offline as offline

    def broken(*args: object, **kwargs: object) -> dict:
        raise RuntimeError("a bug in heedful")

    monkeypatch.setattr(offline, "run_source", broken)
    out = tmp_path / "out"
    assert main(["run", "--source", str(clip), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "unexpected error: RuntimeError: a bug in heedful" in err and "Traceback" not in err
    assert str(out / "error.log") in err
    assert "Traceback" in (out / "error.log").read_text() and "broken" in (out / "error.log").read_text()


def test_a_full_disk_is_one_message_and_keeps_the_summary(
    clip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    import heedful.io.sinks as sinks

    written = []

    def full(self: object, record: dict) -> None:
        if len(written) >= 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "out" / "frames.jsonl"))
        written.append(record)

    monkeypatch.setattr(sinks.JsonlWriter, "write", full)
    out = tmp_path / "out"
    code = main(["run", "--source", str(clip), "--out", str(out), "--quiet"])
    _refused(capsys, code, "no space left on the device")
    assert (out / "summary.json").exists()


def test_onnx_sessions_turn_telemetry_off(monkeypatch: pytest.MonkeyPatch) -> None:
    import onnxruntime as ort

    from heedful.modules.accel import onnx_providers

    calls = []
    monkeypatch.setattr(ort, "disable_telemetry_events", lambda: calls.append(1))
    onnx_providers("cpu")
    assert calls == [1]
