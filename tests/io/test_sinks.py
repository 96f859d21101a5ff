from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from heedful.io.sinks import (
    JsonlError,
    JsonlWriter,
    VideoWriter,
    read_jsonl,
    to_jsonable,
    write_bytes_atomic,
    write_json_atomic,
)
from heedful.io.sources import open_source


def test_jsonl_many_writes_then_partial_last_line(tmp_path: Path) -> None:
    with JsonlWriter(tmp_path) as w:
        for i in range(500):
            w.write({"frame": i, "t": i / 30})
    path = tmp_path / "frames.jsonl"
    with open(path, "ab") as f:
        f.write(b'{"frame": 500, "t": 16.6')  # what a kill mid-line would leave
    records = read_jsonl(path)
    assert [r["frame"] for r in records] == list(range(500))
    # a new writer trims the partial line before appending
    with JsonlWriter(tmp_path) as w:
        assert w.dropped_bytes == len(b'{"frame": 500, "t": 16.6')
        w.write({"frame": 500})
    assert [r["frame"] for r in read_jsonl(path)] == list(range(501))


def test_corrupted_terminated_line_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "frames.jsonl"
    path.write_text('{"a": 1}\n{"a": 2\n{"a": 3}\n')
    with pytest.raises(JsonlError, match=r"frames.jsonl:2: corrupted"):
        read_jsonl(path)
    path.write_text('{"a": 1}\n[1, 2]\n')
    with pytest.raises(JsonlError, match=r":2: expected a JSON object"):
        read_jsonl(path)


def test_numpy_types_serialise(tmp_path: Path) -> None:
    record = {
        "i": np.int64(3),
        "f": np.float32(0.5),
        "b": np.bool_(True),
        "arr": np.arange(4, dtype=np.int16).reshape(2, 2),
        "nan": float("nan"),
        "inf": np.float64(np.inf),
        "farr": np.array([1.5, np.nan]),
        "tuple": (1, 2),
        "path": Path("a/b"),
        np.int64(7): "numpy key",
    }
    with JsonlWriter(tmp_path, "out.jsonl") as w:
        w.write(record)
    (back,) = read_jsonl(tmp_path / "out.jsonl")
    assert back == {
        "i": 3,
        "f": 0.5,
        "b": True,
        "arr": [[0, 1], [2, 3]],
        "nan": None,
        "inf": None,
        "farr": [1.5, None],
        "tuple": [1, 2],
        "path": "a/b",
        "7": "numpy key",
    }
    assert isinstance(to_jsonable(np.int32(1)), int)


def test_unserialisable_record_writes_nothing(tmp_path: Path) -> None:
    with JsonlWriter(tmp_path) as w:
        w.write({"ok": 1})
        with pytest.raises(TypeError, match=r"\['tracks'\]\[1\]: cannot serialise a object"):
            w.write({"tracks": [1, object()]})
    assert read_jsonl(tmp_path / "frames.jsonl") == [{"ok": 1}]


def test_killed_writer_leaves_readable_file(tmp_path: Path) -> None:
    code = (
        "import sys; from heedful.io.sinks import JsonlWriter\n"
        "w = JsonlWriter(sys.argv[1])\n"
        "i = 0\n"
        "while True:\n"
        "    w.write({'frame': i, 'pad': 'x' * 3000}); i += 1\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)])
    path = tmp_path / "frames.jsonl"
    deadline = time.monotonic() + 20
    while (not path.exists() or path.stat().st_size < 200_000) and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    records = read_jsonl(path)
    assert len(records) > 10
    assert [r["frame"] for r in records] == list(range(len(records)))


def test_atomic_json_write_and_failed_serialisation(tmp_path: Path) -> None:
    path = tmp_path / "summary.json"
    write_json_atomic(path, {"frames": np.int64(10), "mean": np.float64(0.25)})
    assert json.loads(path.read_text()) == {"frames": 10, "mean": 0.25}
    before = path.read_bytes()
    with pytest.raises(TypeError):
        write_json_atomic(path, {"frames": 11, "bad": {"deep": [object()]}})
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_atomic_bytes_write_replaces_and_cleans_up(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "blob.bin"
    write_bytes_atomic(path, b"one")
    write_bytes_atomic(path, b"two")
    assert path.read_bytes() == b"two"
    assert [p.name for p in path.parent.iterdir()] == ["blob.bin"]
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # a normal file mode, not mkstemp's 0600


def _frames(n: int, size: tuple[int, int]) -> list[np.ndarray]:
    w, h = size
    out = []
    for i in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 0] = 220  # red in RGB
        img[: 4 + i, :8] = 255
        out.append(img)
    return out


def test_video_writer_renames_on_close(tmp_path: Path) -> None:
    path = tmp_path / "annotated.mp4"
    writer = VideoWriter(path, fps=10)
    for img in _frames(10, (64, 48)):
        writer.write(img)
    # the final name appears only on close (the encoder may still hold the frames: H.264 looks ahead)
    assert not path.exists() and writer.codec == "h264"
    assert writer.close() == path
    assert sorted(p.name for p in tmp_path.iterdir()) == ["annotated.mp4"]
    import av

    with av.open(str(path)) as container:  # H.264 in an MP4, in the pixel format browsers decode
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264" and stream.codec_context.pix_fmt == "yuv420p"
    frames = list(open_source(path))
    assert len(frames) == 10 and frames[0].image.shape == (48, 64, 3)
    r, g, b = frames[5].image[30:, 20:].reshape(-1, 3).mean(axis=0)
    assert r > 180 and g < 60 and b < 60  # RGB in, RGB out


def test_video_writer_odd_size_and_mismatch(tmp_path: Path) -> None:
    with VideoWriter(tmp_path / "odd.mp4", fps=5, size=(65, 49)) as writer:
        for img in _frames(3, (65, 49)):
            writer.write(img)
        with pytest.raises(ValueError, match="65x49"):
            writer.write(np.zeros((48, 64, 3), np.uint8))
    src = open_source(tmp_path / "odd.mp4")
    assert (src.width, src.height) == (66, 50)


def test_video_writer_falls_back_to_mp4v_without_h264(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import heedful.io.sinks as sinks

    def no_h264(*args: object) -> None:
        raise ImportError("No module named 'av'")

    monkeypatch.setattr(sinks, "_H264", no_h264)
    writer = VideoWriter(tmp_path / "out.mp4", fps=5, size=(32, 24))
    assert writer.codec == "mp4v" and writer.path == tmp_path / "out.mp4"
    assert writer.note and "h264 (ImportError" in writer.note
    for img in _frames(3, (32, 24)):
        writer.write(img)
    writer.close()
    assert len(list(open_source(tmp_path / "out.mp4"))) == 3


def test_video_writer_falls_back_to_mjpg(tmp_path: Path) -> None:
    writer = VideoWriter(tmp_path / "out.weird", fps=5, size=(32, 24))
    assert writer.path == tmp_path / "out.avi" and writer.note and "MJPG" in writer.note
    for img in _frames(2, (32, 24)):
        writer.write(img)
    writer.close()
    assert len(list(open_source(tmp_path / "out.avi"))) == 2


def test_video_writer_aborts_on_error(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with VideoWriter(tmp_path / "crash.mp4", fps=5) as writer:
            writer.write(_frames(1, (32, 24))[0])
            raise RuntimeError("pipeline failed")
    assert list(tmp_path.iterdir()) == []


def test_plain_records_take_the_fast_path_with_the_same_output() -> None:
    """dumps() hands plain data straight to the C encoder; the output is that of the Python walk."""
    from heedful.io.sinks import dumps

    plain = {"index": 3, "t": 0.1, "ran": ["detector"], "tracks": [{"xyxy": [1.5, 2.0, 3.0, 4.0], "id": 7}],
             "np": np.float64(2.5), "ints": np.arange(3), "flag": np.bool_(False), "name": "ü"}  # fmt: skip
    assert dumps(plain) == json.dumps(to_jsonable(plain), separators=(",", ":"), ensure_ascii=False)
    odd = {"nan": float("nan"), "path": Path("a"), "set": {2, 1}, np.int64(4): 1}  # the walk's cases
    assert json.loads(dumps(odd)) == {"nan": None, "path": "a", "set": [1, 2], "4": 1}
    assert dumps(plain, indent=2) == json.dumps(to_jsonable(plain), indent=2, ensure_ascii=False)
