from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from heedful.io.sources import ArraySource, SourceError, StreamSource, VideoFileSource, open_source

CLIPS = {  # one clip per container: (file, nominal fps, frames)
    ".mp4": ("carphone-seated.mp4", 29.97002997002997, 120),
    ".avi": ("pets09-walking.avi", 10.0, 795),
    ".mpg": ("city-empty.mpg", 25.0, 190),
}


def _write_avi(path: Path, n: int, size: tuple[int, int] = (96, 64), fps: float = 10.0) -> list[np.ndarray]:
    """An MJPG .avi of ``n`` noisy frames (noise keeps each JPEG large); returns the BGR frames."""
    rng = np.random.default_rng(0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    frames = [rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8) for _ in range(n)]
    for f in frames:
        writer.write(f)
    writer.release()
    return frames


def _diffs(frames: list) -> np.ndarray:
    return np.diff([f.t for f in frames])


@pytest.mark.parametrize("ext", sorted(CLIPS))
def test_real_clip_timestamps(shared_data: Path, ext: str) -> None:
    name, fps, count = CLIPS[ext]
    with open_source(shared_data / "clips" / name) as src:
        assert src.name == Path(name).stem and src.fps == pytest.approx(fps) and src.frame_count == count
        frames = list(src)
    assert [f.index for f in frames] == list(range(count))
    assert frames[0].t == pytest.approx(0.0, abs=1e-9)
    steps = _diffs(frames)
    assert np.all(steps > 0)
    np.testing.assert_allclose(steps, 1.0 / fps, rtol=1e-6)
    assert src.repairs == [] and not src.truncated and src.conversions == []
    image = frames[0].image
    assert image.dtype == np.uint8 and image.shape == (src.height, src.width, 3)


def test_retime_keeps_every_frame(shared_data: Path) -> None:
    src = open_source(shared_data / "clips" / "pets09-walking.avi", fps=30)
    assert src.fps == 10.0  # nominal, from the container
    frames = list(src)
    assert len(frames) == 795
    np.testing.assert_allclose(_diffs(frames), 1.0 / 30, rtol=1e-6)
    assert frames[-1].t == pytest.approx(794 / 30)


def test_file_frames_are_rgb(tmp_path: Path) -> None:
    path = tmp_path / "red.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    for _ in range(3):
        writer.write(
            np.dstack([np.zeros((24, 32)), np.zeros((24, 32)), np.full((24, 32), 255)]).astype(np.uint8)
        )
    writer.release()
    image = next(iter(open_source(str(path)))).image
    r, g, b = image.reshape(-1, 3).mean(axis=0)
    assert r > 200 and g < 50 and b < 50


def test_a_cut_file_yields_frames_before_the_cut(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    _write_avi(path, 30)
    data = path.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    src = open_source(cut)
    assert src.frame_count == 30  # from the header, written before the cut
    frames = list(src)
    assert 5 < len(frames) < 30
    assert [f.index for f in frames] == list(range(len(frames)))
    assert src.last_index == len(frames) - 1 and np.all(_diffs(frames) > 0)
    # the data ends where it was cut: the header's count alone does not make the file truncated
    assert src.short_of_header and not src.truncated


def test_not_a_video(tmp_path: Path) -> None:
    path = tmp_path / "notes.mp4"
    path.write_text("this is not a video\n" * 20)
    with pytest.raises(SourceError, match="ffprobe") as info:
        open_source(path)
    assert str(path) in str(info.value)


def test_zero_frame_files(tmp_path: Path) -> None:
    for name, fourcc in (("empty.avi", "MJPG"), ("empty.mp4", "mp4v")):
        path = tmp_path / name
        cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10.0, (32, 24)).release()
        assert path.exists()
        with pytest.raises(SourceError) as info:
            open_source(path)
        assert str(path) in str(info.value)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="video file not found: .*nope.mp4"):
        open_source(tmp_path / "nope.mp4")
    with pytest.raises(SourceError, match="directory"):
        open_source(str(tmp_path))


def _img(value: int = 0, shape: tuple[int, ...] = (8, 10, 3), dtype: type = np.uint8) -> np.ndarray:
    return np.full(shape, value, dtype=dtype)


def test_repeated_and_backward_timestamps_are_repaired() -> None:
    raw = [0.0, 0.1, 0.1, 0.05, 0.4, 0.5]
    src = ArraySource([(t, _img()) for t in raw], source_fps=10)
    ts = [f.t for f in src]
    assert ts == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert [(r["index"], r["reason"]) for r in src.repairs] == [(2, "repeated"), (3, "backward")]
    assert src.repairs[1]["raw_t"] == 0.05 and src.repairs[1]["repaired_t"] == pytest.approx(0.3)
    assert src.repair_count == 2


def test_missing_timestamps_use_the_period() -> None:
    # all zero, nominal fps known -> i / fps
    src = ArraySource([(0.0, _img())] * 4, source_fps=20)
    assert [f.t for f in src] == pytest.approx([0, 0.05, 0.1, 0.15])
    assert {r["reason"] for r in src.repairs} == {"missing"}
    # no fps: the median of past steps, and 1/30 before there is any
    src = ArraySource([(0.0, _img()), (None, _img()), (0.2, _img()), (0.4, _img()), (None, _img())])
    assert [f.t for f in src] == pytest.approx([0, 1 / 30, 0.2, 0.4, 0.4 + np.median([0.2 - 1 / 30, 0.2])])


def test_clock_reset_is_rebased() -> None:
    raw = [10.0, 10.1, 10.2, 0.0, 0.1, 0.2]  # a stream that reconnects and restarts its clock
    ts = [f.t for f in ArraySource([(t, _img()) for t in raw], source_fps=10)]
    assert ts == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert np.all(np.diff(ts) > 0)


def test_bare_images_need_fps_and_retime_without_fps() -> None:
    with pytest.raises(ValueError, match="source_fps"):
        list(ArraySource([_img()]))
    ts = [f.t for f in ArraySource([(0.0, _img()), (0.013, _img()), (0.5, _img())], fps=30)]
    assert ts == pytest.approx([0, 1 / 30, 2 / 30])  # unknown source fps: index / F
    ts = [f.t for f in ArraySource([(0.0, _img()), (0.1, _img()), (0.3, _img())], source_fps=10, fps=30)]
    assert ts == pytest.approx([0, 1 / 30, 3 / 30])  # irregular spacing kept proportionally
    with pytest.raises(ValueError, match="fps"):
        ArraySource([_img()], source_fps=10, fps=0)


def test_images_are_normalised_to_rgb_uint8() -> None:
    rgba = _img(0, (8, 10, 4))
    rgba[..., 0], rgba[..., 3] = 200, 9
    images = [
        _img(7, (8, 10)),
        rgba,
        _img(0x1234, (8, 10, 3), np.uint16),
        _img(5, (8, 10, 1)),
        _img(1, (6, 4, 3)),
    ]
    src = ArraySource(images, source_fps=10)
    frames = list(src)
    assert all(f.image.dtype == np.uint8 and f.image.shape[2] == 3 for f in frames)
    assert np.all(frames[0].image == 7)
    assert np.all(frames[1].image[..., 0] == 200) and np.all(frames[1].image[..., 1:] == 0)
    assert np.all(frames[2].image == 0x12)
    assert frames[4].image.shape == (6, 4, 3)
    kinds = [c["kind"] for c in src.conversions]
    assert kinds == ["grey", "alpha dropped", "uint16", "size change"]  # grey reported once
    assert src.conversions[-1]["from"] == [10, 8] and src.conversions[-1]["to"] == [4, 6]
    assert (src.width, src.height) == (4, 6)


def test_realtime_paces_by_timestamp() -> None:
    start = time.monotonic()
    frames = list(ArraySource([_img()] * 6, source_fps=20, realtime=True))
    assert time.monotonic() - start >= 0.24
    assert len(frames) == 6


class FakeCapture:
    """A cv2.VideoCapture stand-in that opens (or not) and then gives ``reads`` frames."""

    def __init__(self, opened: bool, reads: int, clock_ms: float = 0.0) -> None:
        self.opened, self.reads, self.clock_ms, self.released = opened, reads, clock_ms, False

    def isOpened(self) -> bool:  # noqa: N802 (cv2 API)
        return self.opened

    def read(self) -> tuple[bool, np.ndarray | None]:
        if self.reads <= 0:
            return False, None
        self.reads -= 1
        self.clock_ms += 33.0 if self.clock_ms else 0.0
        return True, _img(50)

    def get(self, prop: int) -> float:
        return {cv2.CAP_PROP_FPS: 30.0, cv2.CAP_PROP_POS_MSEC: self.clock_ms}.get(prop, 0.0)

    def release(self) -> None:
        self.released = True


def _factory(captures: list[FakeCapture]):
    def make(target: object) -> FakeCapture:
        return captures.pop(0) if captures else FakeCapture(False, 0)

    return make


def test_stream_reconnects_with_backoff_then_gives_up() -> None:
    sleeps: list[float] = []
    caps = [FakeCapture(True, 3), FakeCapture(False, 0), FakeCapture(True, 2)]
    src = StreamSource(0, capture_factory=_factory(caps), sleep=sleeps.append, reconnect_backoff_s=0.5)
    assert src.name == "camera0" and src.fps == 30.0
    frames = []
    with pytest.raises(SourceError, match=r"camera 0 .*after 5 attempts"):
        for f in src:
            frames.append(f)
    assert [f.index for f in frames] == list(range(5))
    assert np.all(_diffs(frames) > 0) and src.clock == "wall"
    assert src.reconnects == 1
    assert sleeps[:2] == [0.5, 1.0]  # the first reconnect failed, the second worked
    assert sleeps[2:] == [0.5, 1.0, 2.0, 4.0, 8.0]  # then five failed attempts


def test_stream_open_failure_names_the_source() -> None:
    sleeps: list[float] = []
    url = "rtsp://user:secret@cam.local/stream"
    with pytest.raises(SourceError, match=r"after 3 attempts") as info:
        StreamSource(url, capture_factory=_factory([]), sleep=sleeps.append, reconnect_attempts=3)
    assert "cam.local/stream" in str(info.value) and "secret" not in str(info.value)
    assert sleeps == [0.5, 1.0]


def test_stream_uses_its_own_clock_when_it_has_one() -> None:
    src = StreamSource(
        0, capture_factory=_factory([FakeCapture(True, 4, clock_ms=1000.0)]), sleep=lambda s: None
    )
    with pytest.raises(SourceError):
        ts = []
        for f in src:
            ts.append(f.t)
    assert src.clock == "source" and ts == pytest.approx([0, 0.033, 0.066, 0.099])


def test_open_source_dispatch(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="camera 7 after 1 attempt;"):
        open_source("7", reconnect_attempts=1)
    path = tmp_path / "x.avi"
    _write_avi(path, 3)
    assert isinstance(open_source(f"file://{path}"), VideoFileSource)
    with pytest.raises(TypeError):
        open_source(1.5)  # type: ignore[arg-type]


class _GapCapture(FakeCapture):
    """Frames ``0..good-1``, then one failed read, then (``resumes``) frames that still decode."""

    def __init__(self, good: int, header: int, resumes: bool) -> None:
        super().__init__(True, good)
        self.header, self.resumes = header, resumes

    def grab(self) -> bool:
        return self.resumes

    def get(self, prop: int) -> float:
        return float(self.header) if prop == cv2.CAP_PROP_FRAME_COUNT else super().get(prop)


@pytest.mark.parametrize(
    ("resumes", "truncated"),
    [(True, True), (False, False)],
    ids=["the decoder failed before the container's end", "the container ended before the header's count"],
)
def test_truncated_only_when_the_decoder_fails_before_the_end(
    tmp_path: Path, resumes: bool, truncated: bool
) -> None:
    path = tmp_path / "clip.mp4"
    path.write_bytes(b"stand-in")
    src = VideoFileSource(path, capture_factory=lambda _: _GapCapture(6, 20, resumes))
    frames = list(src)
    assert len(frames) == 6 and src.frame_count == 20
    assert src.truncated is truncated and src.short_of_header
