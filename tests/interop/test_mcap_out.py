"""``heedful run --mcap``: the MCAP recordings read back with the libraries Foxglove and ROS 2 use.

The records come from one real run of the shared clip (``--log full``, 12 frames), the images are
the clip's frames; each test drives :class:`McapSink` with them and reads the file back with the
``mcap`` reader, mcap-ros2-support's decoder, rosbags (our stand-in for ``ros2 bag``) and, where
the ``ros`` extra is installed, rclpy.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

pytest.importorskip("mcap.reader", reason="the interop extra (bash scripts/install-extras.sh interop)")
pytest.importorskip("foxglove.messages", reason="the interop extra (bash scripts/install-extras.sh interop)")
pytest.importorskip("rosbags.typesys", reason="the interop extra (bash scripts/install-extras.sh interop)")

from mcap.reader import make_reader  # noqa: E402
from mcap.writer import Writer  # noqa: E402

from heedful.cli import main  # noqa: E402
from heedful.interop.files import partial_path  # noqa: E402
from heedful.interop.mcap_out import (  # noqa: E402
    ANNOTATIONS_TOPIC,
    DECISIONS_TOPIC,
    DETECTIONS_TOPIC,
    IMAGE_TOPIC,
    JSON_TOPICS,
    LATENCY_TOPIC,
    POSES_TOPIC,
    TRACKS_TOPIC,
    McapSink,
    box_label,
    is_own,
    library_id,
    payloads,
)
from heedful.interop.ros2_msgdefs import MSGDEFS, schema_text  # noqa: E402
from heedful.types import KEYPOINT_MIN_CONF  # noqa: E402

CLIP = "clips/pets09-walking.avi"
BASE_NS = 1_700_000_000_250_000_000  # a bag's first message time: every stamp is shifted by it


@pytest.fixture(scope="module")
def frames(
    shared_data: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[list[np.ndarray], list[dict]]:
    """The RGB images and ``--log full`` records of 12 frames of a real ``heedful run``."""
    out = tmp_path_factory.mktemp("run") / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HEEDFUL_CACHE", str(tmp_path_factory.mktemp("cache")))
        args = ["run", "--source", str(shared_data / CLIP), "--out", str(out), "--log", "full"]
        assert main([*args, "--max-frames", "12", "--quiet"]) == 0
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    capture = cv2.VideoCapture(str(shared_data / CLIP))
    images = []
    for _ in records:  # a file is read without drops: record i is frame i
        ok, bgr = capture.read()
        assert ok
        images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    capture.release()
    assert [r["index"] for r in records] == list(range(12))
    return images, records


def _record(path: Path, images: list[np.ndarray], records: list[dict], **options: Any) -> Path:
    sink = McapSink(path, **options)
    for image, record in zip(images, records):
        sink.write(image, record)
    sink.close()
    return path


@pytest.fixture(scope="module")
def foxglove_file(frames: tuple[list, list], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _record(tmp_path_factory.mktemp("fox") / "run.mcap", *frames, time_base_ns=BASE_NS)


@pytest.fixture(scope="module")
def ros2_file(frames: tuple[list, list], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _record(tmp_path_factory.mktemp("ros2") / "run.mcap", *frames, ros2=True, time_base_ns=BASE_NS)


def _messages(path: Path) -> dict[str, list[Any]]:
    """topic -> its (schema, channel, message) in log-time order."""
    out: dict[str, list[Any]] = defaultdict(list)
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            out[channel.topic].append((schema, channel, message))
    return out


def _stamp(record: dict) -> int:
    return BASE_NS + round(record["t"] * 1e9)


def _proto_class(schema: Any) -> Any:
    """The protobuf message class of a schema, built from the descriptors it carries."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.AddSerializedFile(file.SerializeToString())
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def test_foxglove_file_has_one_message_per_frame_on_each_channel_at_source_time(
    foxglove_file: Path, frames: tuple[list, list]
) -> None:
    _, records = frames
    with open(foxglove_file, "rb") as stream:
        reader = make_reader(stream)
        header, summary = reader.get_header(), reader.get_summary()
    assert header.library == library_id() and header.library.startswith("heedful ")
    assert summary is not None and summary.statistics is not None
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == {IMAGE_TOPIC, ANNOTATIONS_TOPIC, *JSON_TOPICS}
    kinds = {t: (c.message_encoding, summary.schemas[c.schema_id].encoding) for t, c in channels.items()}
    assert kinds[IMAGE_TOPIC] == kinds[ANNOTATIONS_TOPIC] == ("protobuf", "protobuf")
    assert summary.schemas[channels[IMAGE_TOPIC].schema_id].name == "foxglove.CompressedImage"
    assert summary.schemas[channels[ANNOTATIONS_TOPIC].schema_id].name == "foxglove.ImageAnnotations"
    assert all(kinds[t] == ("json", "jsonschema") for t in JSON_TOPICS)
    counts = summary.statistics.channel_message_counts
    assert {t: counts[c.id] for t, c in channels.items()} == dict.fromkeys(channels, len(records))
    expected = [_stamp(r) for r in records]
    for topic, messages in _messages(foxglove_file).items():
        assert [m.log_time for _, _, m in messages] == expected, topic
        assert [m.publish_time for _, _, m in messages] == expected, topic
        assert [m.sequence for _, _, m in messages] == [r["index"] for r in records], topic
    image_class = _proto_class(summary.schemas[channels[IMAGE_TOPIC].schema_id])
    for (_, _, message), stamp in zip(_messages(foxglove_file)[IMAGE_TOPIC], expected):
        image = image_class.FromString(message.data)
        assert image.format == "jpeg" and image.frame_id == "camera"
        assert image.timestamp.seconds * 10**9 + image.timestamp.nanos == stamp
    with open(foxglove_file, "rb") as stream:
        (metadata,) = list(make_reader(stream).iter_metadata())
    assert metadata.name == "heedful" and json.loads(metadata.metadata["stream"]) == records[0]["stream"]


def test_annotations_draw_every_box_and_style_estimates_apart(
    foxglove_file: Path, frames: tuple[list, list]
) -> None:
    _, records = frames
    tracks = [t for r in records for t in r["tracks"]]
    assert {t["measured"] for t in tracks} == {True, False}, (
        "the run should hold measured and estimated boxes"
    )
    messages = _messages(foxglove_file)[ANNOTATIONS_TOPIC]
    decode = _proto_class(messages[0][0]).FromString
    styles: dict[bool, set[tuple]] = {True: set(), False: set()}
    skeleton = records[0]["stream"]["pose_layout"]["skeleton"]
    for (_, _, message), record in zip(messages, records):
        shown = decode(message.data)
        stamps = {a.timestamp.seconds * 10**9 + a.timestamp.nanos for a in [*shown.points, *shown.texts]}
        assert stamps <= {_stamp(record)}
        boxes = [a for a in shown.points if a.type == 2]  # LINE_LOOP: the closed polygons
        assert len(boxes) == len(record["tracks"]) == len(shown.texts)
        for box, label, track in zip(boxes, shown.texts, record["tracks"]):
            x1, y1, x2, y2 = track["xyxy"]
            assert [(p.x, p.y) for p in box.points] == [(x1, y1), (x2, y1), (x2, y2), (x1, y2)]
            c = box.outline_color
            styles[track["measured"]].add((box.thickness, c.r, c.g, c.b, c.a))
            assert label.text == box_label(track)
            assert label.text.startswith(f"#{track['id']} {track['class']} {track['score']:.2f}")
            assert ("est" in label.text.split()) == (not track["measured"])
            if not track["measured"]:
                assert label.text.endswith(f"est {track['age_ms']:.0f}ms")
        points = [a for a in shown.points if a.type == 1]  # POINTS: keypoints above the threshold
        limbs = [a for a in shown.points if a.type == 4]  # LINE_LIST: the skeletons
        wanted = [sum(k[2] > KEYPOINT_MIN_CONF for k in p["keypoints"]) for p in record["poses"]]
        assert [len(a.points) for a in points] == [n for n in wanted if n]
        for pose, drawn in zip([p for p, n in zip(record["poses"], wanted) if n], points):
            kept = [k for k in pose["keypoints"] if k[2] > KEYPOINT_MIN_CONF]
            assert [(p.x, p.y) for p in drawn.points] == [(k[0], k[1]) for k in kept]
            assert drawn.outline_color.a == (1.0 if pose["measured"] else pytest.approx(0.8))
        oks = [[k[2] > KEYPOINT_MIN_CONF for k in p["keypoints"]] for p in record["poses"]]
        links = [2 * sum(ok[a] and ok[b] for a, b in skeleton) for ok in oks]
        assert [len(a.points) for a in limbs] == [n for n in links if n]
    (thick,), (thin,) = {s[0] for s in styles[True]}, {s[0] for s in styles[False]}
    assert thick > thin
    assert {s[4] for s in styles[True]} == {1.0} and max(s[4] for s in styles[False]) < 1.0
    assert not {s[1:] for s in styles[True]} & {s[1:] for s in styles[False]}  # never the same colour


def _foxglove_readable(schema: dict, where: str = "$") -> None:
    """What Foxglove's JSON-schema reader takes (mcap typescript/support parseJsonSchema.ts):
    every object lists its properties, every type is one name, no array holds arrays."""
    assert schema["type"] == "object" and isinstance(schema["properties"], dict), where
    for name, field in schema["properties"].items():
        assert field["type"] in {"boolean", "string", "number", "integer", "object", "array"}, (where, name)
        if field["type"] == "object":
            _foxglove_readable(field, f"{where}.{name}")
        elif field["type"] == "array":
            items = field["items"]
            assert items["type"] in {"boolean", "string", "number", "integer", "object"}, (where, name)
            if items["type"] == "object":
                _foxglove_readable(items, f"{where}.{name}[]")


def test_json_channels_follow_their_schemas_and_carry_the_records(
    foxglove_file: Path, frames: tuple[list, list]
) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    _, records = frames
    messages = _messages(foxglove_file)
    for topic in JSON_TOPICS:
        schema = json.loads(messages[topic][0][0].data)
        _foxglove_readable(schema)
        validator = jsonschema.Draft202012Validator(schema)
        for (_, _, message), record in zip(messages[topic], records):
            payload = json.loads(message.data)
            validator.validate(payload)
            assert (payload["frame"], payload["t"]) == (record["index"], record["t"])
    decisions = [json.loads(m.data) for _, _, m in messages[DECISIONS_TOPIC]]
    assert set(json.loads(messages[DECISIONS_TOPIC][0][0].data)["properties"]["modules"]["properties"]) == {
        "detector",
        "pose",
    }
    for payload, record in zip(decisions, records):
        assert payload["ran"] == record["ran"]
        assert set(payload["modules"]) == set(record["decisions"])
        for name, shown in payload["modules"].items():
            given = record["decisions"][name]
            assert (shown["run"], shown["gain"], shown["lambda"]) == (
                given["run"],
                given["gain"],
                given["lambda"],
            )
            assert shown["price"] == pytest.approx(given["lambda"] * given["cost_ms"])
            if given["g1"]:
                assert shown["why"] == given["g1_reason"]
            else:
                assert shown["why"] == ("worth its cost" if given["run"] else "not worth its cost")
    for (_, _, message), record in zip(messages[LATENCY_TOPIC], records):
        shown = json.loads(message.data)
        assert shown["latency_ms"] == record["latency_ms"] and shown["age_ms"] == record["age_ms"]
        assert shown["dropped_before"] == record["dropped_before"]
    for (_, _, message), record in zip(messages[POSES_TOPIC], records):
        shown = json.loads(message.data)["poses"]
        assert [p["track_id"] for p in shown] == [p["track_id"] for p in record["poses"]]
        for pose, given in zip(shown, record["poses"]):
            assert np.column_stack([pose["x"], pose["y"], pose["confidence"]]).tolist() == given["keypoints"]
            assert pose["score"] == given["score"]
    for (_, _, message), record in zip(messages[TRACKS_TOPIC], records):
        given = [{k: v for k, v in track.items() if v is not None} for track in record["tracks"]]
        assert json.loads(message.data)["tracks"] == given


def test_images_are_jpeg_of_the_rgb_frames(tmp_path: Path) -> None:
    image = np.zeros((48, 64, 3), np.uint8)
    image[:, :32] = (230, 20, 20)  # red on the left, blue on the right, in RGB
    image[:, 32:] = (20, 20, 230)
    record = {"index": 0, "t": 1.5, "tracks": [], "poses": [], "decisions": {}}
    for ros2 in (False, True):
        path = _record(tmp_path / f"{ros2}.mcap", [image], [record], ros2=ros2)
        (_, _, message), *_ = _messages(path)[IMAGE_TOPIC]
        assert message.log_time == 1_500_000_000
        jpeg = message.data[message.data.index(b"\xff\xd8") :]  # past the protobuf or CDR fields
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        assert rgb.shape == image.shape
        assert np.abs(rgb.astype(int) - image).mean() < 6


def test_ros2_file_reads_back_with_mcap_ros2_and_rosbags(ros2_file: Path, frames: tuple[list, list]) -> None:
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    _, records = frames
    with open(ros2_file, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        header, summary = reader.get_header(), reader.get_summary()
        decoded = defaultdict(list)
        for schema, channel, message, value in reader.iter_decoded_messages():
            decoded[channel.topic].append((schema, channel, message, value))
    assert header.profile == "ros2" and header.library == library_id()
    assert summary is not None
    types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert types == {
        IMAGE_TOPIC: "sensor_msgs/msg/CompressedImage",
        DETECTIONS_TOPIC: "vision_msgs/msg/Detection2DArray",
        **dict.fromkeys(JSON_TOPICS, "std_msgs/msg/String"),
    }
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {t: len(v) for t, v in decoded.items()} == dict.fromkeys(types, len(records))

    def check_detections(value: Any, record: dict, stamp: int) -> None:
        assert value.header.stamp.sec * 10**9 + value.header.stamp.nanosec == stamp
        assert value.header.frame_id == "camera"
        assert [d.id for d in value.detections] == [str(t["id"]) for t in record["tracks"]]
        for detection, track in zip(value.detections, record["tracks"]):
            x1, y1, x2, y2 = track["xyxy"]
            box = detection.bbox
            assert (box.center.position.x, box.center.position.y) == pytest.approx(
                ((x1 + x2) / 2, (y1 + y2) / 2)
            )
            assert (box.size_x, box.size_y) == pytest.approx((x2 - x1, y2 - y1))
            (result,) = detection.results
            assert (result.hypothesis.class_id, result.hypothesis.score) == (track["class"], track["score"])

    for (_, _, message, value), record in zip(decoded[DETECTIONS_TOPIC], records):
        assert message.log_time == _stamp(record)
        check_detections(value, record, _stamp(record))
    for (_, _, message, value), record in zip(decoded[IMAGE_TOPIC], records):
        assert (
            value.header.stamp.sec * 10**9 + value.header.stamp.nanosec == message.log_time == _stamp(record)
        )
        assert value.format == "rgb8; jpeg compressed bgr8" and bytes(value.data[:2]) == b"\xff\xd8"
    for topic in JSON_TOPICS:
        for (_, _, _, value), record in zip(decoded[topic], records):
            assert json.loads(value.data) == json.loads(json.dumps(payloads(record)[topic]))

    with AnyReader([ros2_file]) as bag:  # rosbags reads the types from the file's own definitions
        assert {c.topic: (c.msgtype, c.msgcount) for c in bag.connections} == {
            t: (name, len(records)) for t, name in types.items()
        }
        seen = defaultdict(list)
        for connection, timestamp, raw in bag.messages():
            seen[connection.topic].append((timestamp, bag.deserialize(raw, connection.msgtype)))
    for topic in types:
        assert [ts for ts, _ in seen[topic]] == [_stamp(r) for r in records], topic
    for (timestamp, value), record in zip(seen[DETECTIONS_TOPIC], records):
        check_detections(value, record, timestamp)
    for (_, value), record in zip(seen[LATENCY_TOPIC], records):
        assert json.loads(value.data)["latency_ms"] == record["latency_ms"]


def test_ros2_image_and_strings_deserialise_with_rclpy(ros2_file: Path, frames: tuple[list, list]) -> None:
    serialization = pytest.importorskip("rclpy.serialization", reason="the ros extra")
    sensor_msgs = pytest.importorskip("sensor_msgs.msg", reason="the ros extra")
    std_msgs = pytest.importorskip("std_msgs.msg", reason="the ros extra")
    _, records = frames
    messages = _messages(ros2_file)
    for (_, _, message), record in zip(messages[IMAGE_TOPIC], records):
        image = serialization.deserialize_message(message.data, sensor_msgs.CompressedImage)
        assert image.header.stamp.sec * 10**9 + image.header.stamp.nanosec == _stamp(record)
        assert image.header.frame_id == "camera" and bytes(image.data[:2]) == b"\xff\xd8"
    for (_, _, message), record in zip(messages[DECISIONS_TOPIC], records):
        text = serialization.deserialize_message(message.data, std_msgs.String).data
        assert json.loads(text)["ran"] == record["ran"]


def test_ros2_definitions_are_the_released_ones() -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    for store in (Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY):
        released = get_typestore(store).fielddefs
        known = [name for name in MSGDEFS if name in released]
        assert len(known) == 8  # std_msgs, builtin_interfaces, sensor_msgs, geometry_msgs
        for name in known:
            assert get_types_from_msg(MSGDEFS[name], name)[name][1] == released[name][1], (store, name)
    parsed = get_types_from_msg(
        schema_text("vision_msgs/msg/Detection2DArray"), "vision_msgs/msg/Detection2DArray"
    )
    fields = {name: [f[0] for f in parsed[name][1]] for name in parsed}
    assert fields["vision_msgs/msg/Detection2D"] == ["header", "results", "bbox", "id"]  # vision_msgs 4.x
    assert fields["vision_msgs/msg/BoundingBox2D"] == ["center", "size_x", "size_y"]
    assert fields["vision_msgs/msg/Pose2D"] == ["position", "theta"]
    assert fields["vision_msgs/msg/ObjectHypothesisWithPose"] == ["hypothesis", "pose"]
    assert fields["vision_msgs/msg/ObjectHypothesis"] == ["class_id", "score"]
    text = schema_text("sensor_msgs/msg/CompressedImage")
    assert text.startswith(MSGDEFS["sensor_msgs/msg/CompressedImage"])
    assert [line for line in text.splitlines() if line.startswith("MSG: ")] == [
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]


def test_is_own_only_for_files_heedful_wrote(foxglove_file: Path, ros2_file: Path, tmp_path: Path) -> None:
    assert is_own(foxglove_file) and is_own(ros2_file)
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="heedful-lookalike 1.0")
        writer.finish()
    (tmp_path / "notes.mcap").write_text("not an MCAP file\n")
    (tmp_path / "empty.mcap").write_bytes(b"")
    for path in (foreign, tmp_path / "notes.mcap", tmp_path / "empty.mcap", tmp_path / "missing.mcap"):
        assert not is_own(path), path


def test_the_recording_replaces_the_file_only_when_closed(tmp_path: Path, frames: tuple[list, list]) -> None:
    images, records = frames
    path = tmp_path / "run.mcap"
    _record(path, images[:1], records[:1])
    before = path.read_bytes()
    sink = McapSink(path, ros2=True)
    for image, record in zip(images[:3], records[:3]):
        sink.write(image, record)
    assert partial_path(path).exists() and path.read_bytes() == before  # the earlier one stays meanwhile
    sink.close()
    sink.close()  # once only: a second close does nothing
    assert not partial_path(path).exists() and is_own(path)
    assert {t: len(m) for t, m in _messages(path).items()} == dict.fromkeys(
        [IMAGE_TOPIC, DETECTIONS_TOPIC, *JSON_TOPICS], 3
    )
    with pytest.raises(ValueError, match="closed"):
        sink.write(images[0], records[0])


@pytest.mark.parametrize(
    ("options", "error"),
    [
        ({"time_base_ns": -1}, "time_base_ns"),
        ({"time_base_ns": 0.5}, "time_base_ns"),
        ({"jpeg_quality": 0}, "jpeg_quality"),
        ({"jpeg_quality": 101}, "jpeg_quality"),
    ],
)
def test_bad_options_are_refused_before_any_file(tmp_path: Path, options: dict, error: str) -> None:
    with pytest.raises(ValueError, match=error):
        McapSink(tmp_path / "run.mcap", **options)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_run_mcap_is_refused_over_a_file_unless_its_heedfuls(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "run.mcap"

    def run(out: str, *extra: str) -> int:
        args = ["run", "--source", str(shared_data / CLIP), "--out", str(tmp_path / out), "--quiet"]
        return main([*args, "--max-frames", "4", "--mcap", str(target), *extra])

    assert run("first") == 0
    assert is_own(target) and not partial_path(target).exists()
    assert {t: len(m) for t, m in _messages(target).items()} == dict.fromkeys(
        [IMAGE_TOPIC, ANNOTATIONS_TOPIC, *JSON_TOPICS], 4
    )
    first = target.read_bytes()
    capsys.readouterr()
    assert run("second") == 2  # the file exists: refused before any work
    assert "--exist-ok" in capsys.readouterr().err
    assert target.read_bytes() == first and not (tmp_path / "second").exists()
    assert run("third", "--exist-ok", "--max-frames", "3", "--mcap-ros2") == 0
    with open(target, "rb") as stream:
        assert make_reader(stream).get_header().profile == "ros2"
    assert {t: len(m) for t, m in _messages(target).items()} == dict.fromkeys(
        [IMAGE_TOPIC, DETECTIONS_TOPIC, *JSON_TOPICS], 3
    )
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="another-recorder 2.0")
        writer.finish()
    for path in (foreign, tmp_path / "notes.txt"):
        if not path.exists():
            path.write_text("someone's notes\n")
        kept = path.read_bytes()
        capsys.readouterr()
        args = ["run", "--source", str(shared_data / CLIP), "--out", str(tmp_path / "fourth"), "--quiet"]
        assert main([*args, "--max-frames", "2", "--mcap", str(path), "--exist-ok"]) == 2
        assert "heedful did not write it" in capsys.readouterr().err
        assert path.read_bytes() == kept and not partial_path(path).exists()
