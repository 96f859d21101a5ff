"""Rerun recordings (:mod:`heedful.interop.rerun_out`) checked with Rerun's own tools.

A short real run on a shared clip gives the records (``--log full``) and the clip the frames; the
sink is driven with them directly. Every file is checked by ``rerun rrd verify`` and read back by
the SDK's reader (``rerun.chunk.RrdReader``): entity paths, one row per frame on the
``source_time`` timeline at each record's ``t``, and the values logged against the records. The
served mode is checked through a real client: the ``rerun`` tool connected to the relay saves what
it receives. Analytics stay off: the module turns them off in this process, and every ``rerun``
command-line process gets a private config saying so (``rerun_out.cli_env``).
"""

from __future__ import annotations

import os
import socket
import subprocess
import time
import urllib.request
import warnings
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

rr = pytest.importorskip("rerun", reason="the interop extra: bash scripts/install-extras.sh interop")

import pyarrow as pa  # noqa: E402
import rerun_cli  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

from heedful import cli  # noqa: E402
from heedful.interop import rerun_out  # noqa: E402
from heedful.interop.files import partial_path  # noqa: E402
from heedful.io.sinks import read_jsonl  # noqa: E402
from heedful.io.sources import open_source  # noqa: E402
from heedful.types import KEYPOINT_MIN_CONF  # noqa: E402

RERUN = Path(rerun_cli.__file__).with_name("rerun")  # the binary itself, not the Python wrapper
CLIP = "clips/pets09-walking.avi"
FRAMES = 12


@pytest.fixture(scope="module", autouse=True)
def _analytics_off_and_strict():
    """Analytics off before anything is served here; SDK misuse raises instead of warning."""
    with pytest.MonkeyPatch.context() as patch:
        patch.delenv("FORCE_RERUN_ANALYTICS", raising=False)
        before = os.environ.get("XDG_CONFIG_HOME")
        assert rerun_out.analytics_off()
        assert os.environ.get("XDG_CONFIG_HOME") == before  # the private config was for one read only
        was_strict = rr.strict_mode()
        rr.set_strict_mode(True)
        yield
        rr.set_strict_mode(was_strict)


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    return rerun_out.cli_env(tmp_path_factory.mktemp("rerun-config"))


@pytest.fixture(scope="module")
def run(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[list[dict], list[np.ndarray]]:
    """A real run's full records and the RGB frames they were decided on."""
    clip = shared_data / CLIP
    out = tmp_path_factory.mktemp("run") / "out"
    argv = ["run", "--source", str(clip), "--out", str(out), "--max-frames", str(FRAMES), "--log", "full"]
    assert cli.main([*argv, "--quiet"]) == 0
    records = read_jsonl(out / "frames.jsonl")
    assert len(records) == FRAMES and "stream" in records[0]
    wanted = {r["index"] for r in records}
    images: dict[int, np.ndarray] = {}
    with open_source(clip) as source:
        for frame in source:
            if frame.index in wanted:
                images[frame.index] = frame.image
            if len(images) == len(wanted):
                break
    return records, [images[r["index"]] for r in records]


def _record(path: Path, records: list[dict], images: list[np.ndarray], **kwargs: Any) -> Path:
    sink = rerun_out.RerunSink(path, **kwargs)
    for image, record in zip(images, records, strict=True):
        sink.write(image, record)
    sink.close()
    return path


def _verify(path: Path, env: dict[str, str]) -> None:
    done = subprocess.run([str(RERUN), "rrd", "verify", str(path)], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "verified without error" in done.stderr


def _rows(path: Path) -> dict[str, list[dict[str, Any]]]:
    """entity path -> its rows (``source_time`` in ns, None when static), ordered in time."""
    reader = RrdReader(path)
    (store,) = reader.recordings()
    assert store.application_id == "heedful"
    rows: dict[str, list[dict[str, Any]]] = {}
    for chunk in reader.stream(store=store).to_chunks():
        assert chunk.timeline_names in ([], ["source_time"]), chunk.timeline_names  # no wall clock
        batch = chunk.to_record_batch()
        columns = {n: batch.column(n) for n in batch.schema.names if not n.startswith("rerun.controls")}
        times = columns.pop("source_time").cast(pa.int64()).to_pylist() if "source_time" in columns else None
        values = {n: c.to_pylist() for n, c in columns.items()}
        for i in range(batch.num_rows):
            row = {n: v[i] for n, v in values.items()}
            row["t_ns"] = times[i] if times is not None else None
            rows.setdefault(chunk.entity_path, []).append(row)
    for entity in rows.values():
        entity.sort(key=lambda row: -1 if row["t_ns"] is None else row["t_ns"])
    return rows


def _ns(t: float) -> int:
    return round(t * 1e9)


def test_recording_verifies_and_reads_back_as_the_records(run, env, tmp_path: Path) -> None:
    records, images = run
    path = _record(tmp_path / "run.rrd", records, images)
    _verify(path, env)
    rows = _rows(path)
    times = [_ns(r["t"]) for r in records]
    modules = list(records[0]["stream"]["modules"])

    # one row per frame, at the frame's t, on every per-frame entity
    per_frame = ["/camera/image", "/camera/boxes/measured", "/camera/boxes/estimated"]
    per_frame += [f"/modules/{m}/{q}" for m in modules for q in ("run", "gain", "price")]
    for entity in per_frame:
        assert [row["t_ns"] for row in rows[entity]] == times, entity

    # the image is the frame, JPEG-encoded
    for row, image in zip(rows["/camera/image"][:2], images, strict=False):
        assert row["EncodedImage:media_type"] == ["image/jpeg"]
        decoded = cv2.imdecode(np.frombuffer(bytes(row["EncodedImage:blob"][0]), np.uint8), cv2.IMREAD_COLOR)
        decoded = cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)
        assert decoded.shape == image.shape
        assert np.abs(decoded.astype(int) - image.astype(int)).mean() < 4.0  # JPEG noise, not a swap

    # boxes, split by measured, with their labels
    for kind, measured in (("measured", True), ("estimated", False)):
        for row, record in zip(rows[f"/camera/boxes/{kind}"], records, strict=True):
            tracks = [t for t in record["tracks"] if t["measured"] == measured]
            centers = row["Boxes2D:centers"]
            assert len(centers) == len(tracks)
            for (cx, cy), track in zip(centers, tracks, strict=True):
                x0, y0, x1, y1 = track["xyxy"]
                assert (cx, cy) == pytest.approx(((x0 + x1) / 2, (y0 + y1) / 2), abs=1e-3)
            if tracks:
                labels = row["Boxes2D:labels"]
                assert labels[0].startswith(f"{tracks[0]['id']} {tracks[0]['class']} ")
                assert all(("est" in label) != measured for label in labels)
    assert any(row["Boxes2D:centers"] for row in rows["/camera/boxes/measured"])
    assert any(row["Boxes2D:centers"] for row in rows["/camera/boxes/estimated"])

    # the decisions as time series
    for module in modules:
        for row, record in zip(rows[f"/modules/{module}/run"], records, strict=True):
            assert row["Scalars:scalars"] == [1.0 if record["decisions"][module]["run"] else 0.0]
        for row, record in zip(rows[f"/modules/{module}/price"], records, strict=True):
            decision = record["decisions"][module]
            assert row["Scalars:scalars"] == [pytest.approx(decision["cost_ms"] * decision["lambda"])]
        for row, record in zip(rows[f"/modules/{module}/gain"], records, strict=True):
            assert row["Scalars:scalars"] == [pytest.approx(record["decisions"][module]["gain"])]
        arrived = [_ns(r["t"]) for r in records if module in r["module_ms"]]
        assert arrived and [row["t_ns"] for row in rows[f"/modules/{module}/latency_ms"]] == arrived
    assert [row["Scalars:scalars"] for row in rows["/frame/latency_ms"]] == [
        [pytest.approx(r["latency_ms"])] for r in records
    ]

    # the pose layout: names and skeleton in a static annotation context on the camera
    layout = records[0]["stream"]["pose_layout"]
    (context,) = rows["/camera"]
    assert context["t_ns"] is None
    ((entry,),) = context["AnnotationContext:context"]
    description = entry["class_description"]
    assert [k["label"] for k in description["keypoint_annotations"]] == layout["keypoint_names"]
    assert len(layout["keypoint_names"]) == 133
    pairs = [[c["keypoint0"], c["keypoint1"]] for c in description["keypoint_connections"]]
    assert pairs == layout["skeleton"]

    # each pose: one entity per person, its seen keypoints with their ids and the layout's class
    expected: dict[str, list[tuple[int, list[int]]]] = {}
    for record in records:
        for pose in record["poses"]:
            conf = np.array([k[2] for k in pose["keypoints"]])
            ids = np.flatnonzero(conf >= KEYPOINT_MIN_CONF).tolist()
            expected.setdefault(f"/camera/poses/{pose['track_id']}", []).append((_ns(record["t"]), ids))
    assert expected, "the run should hold poses"
    for entity, frames in expected.items():
        got = [
            (row["t_ns"], row["Points2D:keypoint_ids"]) for row in rows[entity] if "Points2D:positions" in row
        ]
        assert got == frames, entity
        assert all(row["Points2D:class_ids"] == [0] for row in rows[entity] if "Points2D:class_ids" in row)


def test_time_base_puts_the_frames_on_the_bags_clock(run, env, tmp_path: Path) -> None:
    records, images = run
    base = 1_700_000_000_123_456_789
    path = _record(tmp_path / "bag.rrd", records[:4], images[:4], time_base_ns=base)
    _verify(path, env)
    chunk = next(c for c in RrdReader(path).stream().to_chunks() if c.entity_path == "/camera/image")
    column = chunk.to_record_batch().column("source_time")
    assert pa.types.is_timestamp(column.type)
    assert column.cast(pa.int64()).to_pylist() == [base + _ns(r["t"]) for r in records[:4]]


def test_a_person_who_leaves_is_cleared(run, env, tmp_path: Path) -> None:
    """A pose logged on one frame and absent on the next is cleared there, not left standing."""
    records, images = run
    first = next(i for i, r in enumerate(records) if r["poses"])
    gone = dict(records[first + 1], poses=[])
    path = _record(tmp_path / "gone.rrd", [records[first], gone], images[first : first + 2])
    rows = _rows(path)
    for pose in records[first]["poses"]:
        entity = rows[f"/camera/poses/{pose['track_id']}"]
        assert [row["t_ns"] for row in entity] == [_ns(records[first]["t"]), _ns(gone["t"])]
        assert "Clear:is_recursive" in entity[1] and "Points2D:positions" not in entity[1]


def test_is_own_tells_heedfuls_recordings_from_others(run, tmp_path: Path) -> None:
    records, images = run
    ours = _record(tmp_path / "ours.rrd", records[:2], images[:2])
    assert rerun_out.is_own(ours)
    foreign = tmp_path / "foreign.rrd"
    other = rr.RecordingStream("someone-else")
    other.set_sinks(rr.FileSink(foreign))
    other.log("points", rr.Points2D([[1.0, 2.0]]))
    other.flush()
    other.disconnect()
    assert RrdReader(foreign).recordings()[0].application_id == "someone-else"
    assert not rerun_out.is_own(foreign)
    text = tmp_path / "notes.rrd"
    text.write_text("not a recording\n")
    assert not rerun_out.is_own(text)
    fake = tmp_path / "fake.rrd"
    fake.write_bytes(b"RRF2" + os.urandom(64))
    assert not rerun_out.is_own(fake)
    assert not rerun_out.is_own(tmp_path / "missing.rrd")


def test_the_file_appears_only_on_close(run, env, tmp_path: Path) -> None:
    records, images = run
    path = tmp_path / "run.rrd"
    earlier = _record(path, records[:1], images[:1])
    before = earlier.read_bytes()
    sink = rerun_out.RerunSink(path)
    for image, record in zip(images[:3], records[:3], strict=True):
        sink.write(image, record)
    assert partial_path(path).exists()
    assert path.read_bytes() == before  # the earlier recording stays until this one is complete
    sink.close()
    assert not partial_path(path).exists()
    _verify(path, env)
    assert len(_rows(path)["/camera/image"]) == 3
    with pytest.raises(RuntimeError, match="closed"):
        sink.write(images[0], records[0])
    sink.close()  # a second close is harmless


def test_serve_streams_to_a_client_and_stops(run, env, tmp_path: Path) -> None:
    records, images = run
    sink = rerun_out.RerunSink(None, serve=True)
    assert sink.relay_url is not None and sink.viewer_url is not None
    assert sink.relay_url.startswith("rerun+http://127.0.0.1:") and sink.relay_url.endswith("/relay")
    assert sink.viewer_url.startswith("http://127.0.0.1:")
    relay_port = int(sink.relay_url.rsplit(":", 1)[1].split("/")[0])
    page = urllib.request.urlopen(sink.viewer_url.split("?")[0], timeout=30).read().decode()
    assert '<meta name="rerun-analytics" content="off"' in page  # the viewer it serves sends nothing
    for image, record in zip(images, records, strict=True):
        sink.write(image, record)
    saved = tmp_path / "client.rrd"
    client = subprocess.Popen(
        [str(RERUN), sink.relay_url, "--save", str(saved)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        received = 0
        deadline = time.monotonic() + 120  # liveness bound for a hung client, not a timing test
        while received < len(records) and time.monotonic() < deadline:
            time.sleep(0.2)
            if saved.exists() and saved.stat().st_size:
                with warnings.catch_warnings():  # no footer yet: the reader warns, and reads it
                    warnings.simplefilter("ignore")
                    try:
                        chunks = RrdReader(saved).stream().to_chunks()
                    except ValueError:  # the client has not written its recording's header yet
                        continue
                received = sum(c.num_rows for c in chunks if c.entity_path == "/camera/image")
    finally:
        client.terminate()
        client.wait()
    assert received == len(records)
    sink.close()
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", relay_port), timeout=5):
        pass


@pytest.mark.slow
def test_heedful_run_writes_a_verified_recording_and_guards_the_path(
    shared_data: Path, env, tmp_path: Path
) -> None:
    clip = str(shared_data / CLIP)
    path = tmp_path / "run.rrd"

    def run_cli(out: str, *extra: str) -> int:
        argv = ["run", "--source", clip, "--out", str(tmp_path / out), "--max-frames", "8", "--quiet"]
        return cli.main([*argv, "--rerun", str(path), *extra])

    assert run_cli("first") == 0
    assert path.exists() and not partial_path(path).exists()
    _verify(path, env)
    assert rerun_out.is_own(path)
    records = read_jsonl(tmp_path / "first" / "frames.jsonl")
    rows = _rows(path)
    assert [row["t_ns"] for row in rows["/camera/image"]] == [_ns(r["t"]) for r in records]
    assert len(rows["/modules/detector/run"]) == len(records) and "/camera" in rows

    written = path.read_bytes()
    assert run_cli("second") == 2  # the recording exists: refused without --exist-ok
    assert path.read_bytes() == written and not (tmp_path / "second").exists()
    assert run_cli("third", "--exist-ok") == 0  # heedful's own recording may be replaced
    _verify(path, env)

    foreign = rr.RecordingStream("someone-else")
    foreign.set_sinks(rr.FileSink(path))
    foreign.log("points", rr.Points2D([[1.0, 2.0]]))
    foreign.flush()
    foreign.disconnect()
    theirs = path.read_bytes()
    assert run_cli("fourth", "--exist-ok") == 2  # not heedful's: never replaced
    assert path.read_bytes() == theirs and not partial_path(path).exists()
