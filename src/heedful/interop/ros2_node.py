"""``heedful ros2``: heedful as a ROS 2 node, on the ROS 2 Python wheels from PyPI (extra ``ros``).

The node subscribes to a camera topic (``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``,
sensor-data QoS by default), takes each frame's time from its header stamp (the receive time on
the node's clock when a publisher leaves it zero), runs heedful's live runtime on it (the newest
frame wins; frames the loop had no time for are dropped and counted, as for a camera) and publishes,
per processed frame:

- ``~/results`` (``std_msgs/String``): ``{"header": {"stamp": {"sec", "nanosec"}, "frame_id"},
  "record": ...}`` where ``record`` is the frame's line of frames.jsonl (the versioned schema of
  docs/output.md: tracks with boxes in ``xyxy`` pixels, measured or estimated, poses, what ran and
  why) and ``header`` the input image's, so that a consumer matches results to images by stamp.
- ``~/detections`` (``vision_msgs/Detection2DArray``), where ``vision_msgs`` is importable (a full
  ROS install; for the PyPI wheels ``bash scripts/install-extras.sh ros`` builds it from heedful's
  definitions): one ``Detection2D`` per track (id, class name, score, the box as centre and size,
  :func:`heedful.interop.ros2_msgdefs.detection2d`) under the image's header. Keypoints have no
  standard message: they are in ``~/results``.
- ``~/decisions`` (``std_msgs/String``): per module whether it ran, why, its gain and price, and
  the frame's latency, under the same header.
- ``~/annotated`` (``sensor_msgs/Image``, rgb8), when ``annotated`` is true: the frame as
  ``heedful run --video-out`` draws it.

It also writes ``frames.jsonl`` and ``summary.json`` into ``out`` as ``heedful run`` does. All
settings are declared ROS parameters (``heedful ros2 --ros-args -p image_topic:=/cam/image_raw -p
out:=/tmp/heedful``; ``heedful ros2 --help`` lists them). The node stops on Ctrl-C / SIGTERM, after
``max_frames`` processed frames, or after ``idle_timeout_s`` without an image (0: never).
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from heedful.interop import require
from heedful.interop.images import compressed_to_array, image_to_array, rgb_to_image_fields
from heedful.interop.mcap_content import decision_summary
from heedful.interop.ros2_msgdefs import detection2d
from heedful.io.frame_source import FrameSource
from heedful.io.sinks import dumps

__all__ = ["PARAMETERS", "RosImageSource", "RosPublisher", "main"]

# name -> (default, description): every one a declared parameter of the node
PARAMETERS: dict[str, tuple[Any, str]] = {
    "image_topic": ("/camera/image_raw", "the camera topic to subscribe to"),
    "image_type": (
        "auto",
        "raw (sensor_msgs/Image) | compressed (CompressedImage) | auto (by the topic name)",
    ),
    "qos": ("sensor_data", "the subscription's QoS: sensor_data (best effort, depth 5) | reliable"),
    "out": ("", "output folder for frames.jsonl and summary.json (required)"),
    "exist_ok": (False, "replace an earlier heedful run in out"),
    "annotated": (False, "also publish the annotated image on ~/annotated"),
    "log": ("compact", "what ~/results' records hold: compact | full (docs/output.md)"),
    "policy": (
        "heedful",
        "who decides: heedful | always | parallel | interval-N | ... (heedful run --policy)",
    ),
    "objective": ("generic", "the human's task (docs/relevance.md)"),
    "config": ("", "a YAML or TOML config file (docs/config.md)"),
    "detector": ("auto", "auto | yolox | picodet | fastestdet | onnx:PATH | mediapipe | yolo:MODEL"),
    "pose": ("wholebody", "wholebody | parts | body | rtm:PATH | none"),
    "modules": ("", "the modules scheduled, e.g. detector,pose,aruco (default detector,pose)"),
    "models_dir": ("", "folder with the COCO ONNX models (default $HEEDFUL_MODELS or ../shared/data/models)"),
    "device": ("cpu", "the modules' accelerator: cpu | cuda[:N] | tensorrt[:N] | openvino"),
    "device_model": ("separate", "separate (modules side by side) | shared (one accelerator, queued)"),
    "max_frames": (0, "stop after this many processed frames (0: never)"),
    "idle_timeout_s": (0.0, "stop after this long without an image, in s (0: never)"),
}

_QUEUE = 4  # images waiting for the runtime's reader; the runtime itself keeps only the newest
# the small messages (results, decisions, detections) kept for a reliable subscriber that lags:
# with 10, a subscriber starved of CPU lost one now and then (KEEP_LAST drops the oldest sample
# not yet acknowledged); images keep 5
RESULTS_DEPTH = 100
# on close, at most this long per topic for reliable subscribers to acknowledge the last messages
FLUSH_S = 2.0


class RosImageSource(FrameSource):
    """Frames fed by a subscription callback (:meth:`put`), read by heedful's live runtime.

    Live: the runtime decides on the newest frame and counts what it drops. The callback never
    blocks; when more than a few images wait (the runtime's reader is stalled) the oldest is dropped
    here and counted in ``overflow``. Each frame's header is kept (:meth:`header`) until its
    results are published, so they carry the input's stamp and frame id.
    """

    _bgr = False

    def __init__(self, name: str, idle_timeout_s: float = 0.0) -> None:
        super().__init__(name, live=True)
        self.idle_timeout_s = idle_timeout_s
        self.received = 0
        self.overflow = 0
        self.unstamped = 0
        self._queue: deque[tuple[int, str, np.ndarray]] = deque()
        self._cond = threading.Condition()
        self._ended = False
        self._headers: dict[int, tuple[int, str]] = {}

    def put(self, stamp_ns: int, frame_id: str, image: np.ndarray) -> None:
        with self._cond:
            self.received += 1
            if len(self._queue) >= _QUEUE:
                self._queue.popleft()
                self.overflow += 1
            self._queue.append((stamp_ns, frame_id, image))
            self._cond.notify()

    def end(self) -> None:
        """No more images: the stream ends once the waiting ones are read."""
        with self._cond:
            self._ended = True
            self._cond.notify_all()

    def _read(self) -> tuple[float | None, np.ndarray] | None:
        timeout = self.idle_timeout_s if self.idle_timeout_s > 0 else None
        with self._cond:
            if not self._cond.wait_for(lambda: self._queue or self._ended, timeout=timeout):
                return None  # idle for idle_timeout_s
            if not self._queue:
                return None
            stamp_ns, frame_id, image = self._queue.popleft()
        self._headers[self.last_index + 1] = (stamp_ns, frame_id)
        return stamp_ns / 1e9, image

    def header(self, index: int) -> tuple[int, str]:
        """The stamp (ns) and frame id of frame ``index``, forgotten once asked for, and with it every
        earlier frame's (the runtime processes frames in order)."""
        stamp = self._headers.pop(index, (0, ""))
        for old in [i for i in self._headers if i < index]:
            del self._headers[old]
        return stamp

    def _release(self) -> None:
        self.end()


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    return {
        "stamp": {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000},
        "frame_id": frame_id,
    }


def decisions_message(record: dict[str, Any], header: dict[str, Any]) -> dict[str, Any]:
    """What ``~/decisions`` carries for a frame: per module run, why, gain and price (at the full
    log level; compact records have run and why only: :func:`~heedful.interop.mcap_content.decision_summary`,
    as the recordings), and the frame's latency."""
    modules = {name: decision_summary(d) for name, d in record.get("decisions", {}).items()}
    return {
        "header": header,
        "index": record["index"],
        "t": record["t"],
        "ran": record.get("ran", []),
        "modules": modules,
        "latency_ms": record.get("latency_ms"),
        "dropped_before": record.get("dropped_before", 0),
    }


class RosPublisher:
    """A frame sink (:mod:`heedful.interop.sink`) publishing each processed frame's results."""

    name = "ros2"

    def __init__(
        self, node: Any, source: RosImageSource, log: str, annotated: bool, stats: dict[str, Any]
    ) -> None:
        from sensor_msgs.msg import Image
        from std_msgs.msg import String

        self._string, self._image = String, Image
        self.log = log
        self._source = source
        self._results = node.create_publisher(String, "~/results", RESULTS_DEPTH)
        self._decisions = node.create_publisher(String, "~/decisions", RESULTS_DEPTH)
        self._annotated = node.create_publisher(Image, "~/annotated", 5) if annotated else None
        self._vision = _vision_msgs()
        self._detections = (
            node.create_publisher(self._vision.Detection2DArray, "~/detections", RESULTS_DEPTH)
            if self._vision
            else None
        )
        self._history: deque[list[str]] = deque(maxlen=120)
        self._modules: list[str] = []
        self.published = 0
        self._stats = stats  # summary.json's ros2 object, filled on close (before the summary is written)
        self._started = time.monotonic()

    def write(self, image: np.ndarray, record: dict[str, Any]) -> None:
        stamp_ns, frame_id = self._source.header(record["index"])
        header = _header(stamp_ns, frame_id)
        if "stream" in record:
            self._modules = list(record["stream"].get("modules", {}))
        self._publish(self._results, {"header": header, "record": record})
        self._publish(self._decisions, decisions_message(record, header))
        if self._detections is not None:
            self._detections.publish(self._detection_array(record, stamp_ns, frame_id))
        if self._annotated is not None:
            self._annotated.publish(self._annotated_message(image, record, stamp_ns, frame_id))
        self._history.append(list(record.get("ran", [])))
        self.published += 1

    def _publish(self, publisher: Any, data: dict[str, Any]) -> None:
        msg = self._string()
        msg.data = dumps(data)
        publisher.publish(msg)

    def _detection_array(self, record: dict[str, Any], stamp_ns: int, frame_id: str) -> Any:
        from builtin_interfaces.msg import Time
        from std_msgs.msg import Header

        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        header = Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)
        detections = [detection2d(track, header, _rclpy_make) for track in record["tracks"]]
        return self._vision.Detection2DArray(header=header, detections=detections)

    def _annotated_message(self, image: np.ndarray, record: dict, stamp_ns: int, frame_id: str) -> Any:
        from heedful.runtime.offline import annotated_frame

        drawn = annotated_frame(image, record, self._history, self._modules)
        msg = self._image()
        fields = rgb_to_image_fields(drawn)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.header.frame_id = frame_id
        msg.height, msg.width, msg.encoding = fields["height"], fields["width"], fields["encoding"]
        msg.is_bigendian, msg.step = fields["is_bigendian"], fields["step"]
        msg.data = fields["data"].tobytes()
        return msg

    def close(self) -> None:
        from rclpy.duration import Duration

        # a reliable subscriber gets the last frames' messages before the node goes: what DDS has
        # not yet delivered is lost with the process (a test under load saw 39 of 40 detections)
        for pub in (self._results, self._decisions, self._detections, self._annotated):
            if pub is not None:
                pub.wait_for_all_acked(Duration(seconds=FLUSH_S))
        source = self._source
        self._stats.update(
            received=source.received,
            overflow=source.overflow,
            unstamped=source.unstamped,
            published=self.published,
            detections_topic=self._detections is not None,
            wall_s=time.monotonic() - self._started,
        )


def _vision_msgs() -> Any:
    """``vision_msgs.msg`` where it is importable, else None (the results stay JSON only)."""
    try:
        import vision_msgs.msg as vision
    except ImportError:
        return None
    return vision


def _rclpy_make(type_name: str, **fields: Any) -> Any:
    """An rclpy message of ``type_name`` (``pkg/msg/Type``) from its fields."""
    import importlib

    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)(**fields)


def _image_type(topic: str, image_type: str) -> str:
    if image_type not in ("auto", "raw", "compressed"):
        raise ValueError(f"image_type must be raw, compressed or auto, got {image_type!r}")
    if image_type == "auto":
        return "compressed" if topic.rstrip("/").endswith("compressed") else "raw"
    return image_type


def _qos(name: str) -> Any:
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    if name == "sensor_data":
        return qos_profile_sensor_data
    if name == "reliable":
        return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    raise ValueError(f"qos must be sensor_data or reliable, got {name!r}")


def subscribe(node: Any, source: RosImageSource, topic: str, image_type: str, qos: str) -> Any:
    """Subscribe ``source`` to ``topic``; images that do not decode are logged and skipped."""
    from sensor_msgs.msg import CompressedImage, Image

    kind = _image_type(topic, image_type)
    decode: Callable[[Any], np.ndarray] = compressed_to_array if kind == "compressed" else image_to_array
    warned: set[str] = set()

    def on_image(msg: Any) -> None:
        stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        if stamp_ns == 0:  # an unstamped publisher: the node's clock at receipt
            stamp_ns = node.get_clock().now().nanoseconds
            source.unstamped += 1
        try:
            image = decode(msg)
        except ValueError as exc:
            if str(exc) not in warned:
                warned.add(str(exc))
                node.get_logger().error(f"heedful: skipping an image on {topic}: {exc}")
            return
        source.put(stamp_ns, msg.header.frame_id, image)

    msg_type = CompressedImage if kind == "compressed" else Image
    return node.create_subscription(msg_type, topic, on_image, _qos(qos))


def _parameters(node: Any) -> dict[str, Any]:
    for name, (default, description) in PARAMETERS.items():
        from rcl_interfaces.msg import ParameterDescriptor

        node.declare_parameter(name, default, ParameterDescriptor(description=description))
    return {name: node.get_parameter(name).value for name in PARAMETERS}


def help_text() -> str:
    rows = "\n".join(f"  {name:<15} {default!r:<22} {text}" for name, (default, text) in PARAMETERS.items())
    return (
        "usage: heedful ros2 --ros-args -p NAME:=VALUE ...  (ROS 2 parameters, all declared)\n\n"
        "heedful as a ROS 2 node: subscribes to image_topic, publishes ~/results, ~/decisions and\n"
        "(annotated:=true) ~/annotated per processed frame (docs/interop.md).\n\n"
        f"parameters (name, default, meaning):\n{rows}\n"
    )


def main(argv: list[str]) -> int:
    """``heedful ros2 [--ros-args ...]``: run the node until it stops; the exit status as ``heedful run``'s."""
    import sys

    if any(a in ("-h", "--help") for a in argv) and "--ros-args" not in argv:
        print(help_text())
        return 0
    require("rclpy", "ros", "heedful ros2")
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=["heedful", *argv], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("heedful")
    try:
        params = _parameters(node)
        built = _build(params)
    except (ValueError, FileNotFoundError, ImportError) as exc:
        print(f"heedful ros2: {exc}", file=sys.stderr)
        node.destroy_node()
        rclpy.shutdown()
        return 2
    pipeline, out, stop_relevance = built
    source = RosImageSource(params["image_topic"], float(params["idle_timeout_s"]))
    stats: dict[str, Any] = {}
    publisher = RosPublisher(node, source, params["log"], bool(params["annotated"]), stats)
    subscribe(node, source, params["image_topic"], params["image_type"], params["qos"])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, name="heedful-ros2-spin", daemon=True)
    spinner.start()
    node.get_logger().info(
        f"heedful: listening on {params['image_topic']}, publishing on {node.get_name()}/results"
    )
    from heedful.runtime.offline import run_source

    try:
        summary = run_source(
            pipeline, source, out, max_frames=int(params["max_frames"]) or None, progress=False,
            extra_summary={"ros2": stats}, device=params["device_model"], warmup=False, log=params["log"],
            sinks=[publisher],
        )  # fmt: skip
    finally:
        stop_relevance()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()
        spinner.join(timeout=5)
    print(
        f"heedful ros2: {summary['frames']} frames processed of {source.received} received "
        f"({summary['frames_dropped']} dropped, {source.overflow} overflowed), {publisher.published} "
        f"published ({summary['stopped_by']}); outputs in {out}",
        file=sys.stderr,
    )
    return 3 if summary["status"] == "failed" else 0


def _build(params: dict[str, Any]) -> tuple[Any, Any, Callable[[], None]]:
    """The pipeline and the claimed output folder from the node's parameters (as ``heedful run``)."""
    from pathlib import Path

    from heedful.api import build_loop, live_policy
    from heedful.config import config_from_data
    from heedful.io.outdir import claim
    from heedful.scene.objectives import resolve_objective
    from heedful.stages.plugins import resolve_modules

    if not params["out"]:
        raise ValueError("the parameter out is required: --ros-args -p out:=FOLDER (frames.jsonl goes there)")
    if params["log"] not in ("compact", "full"):
        raise ValueError(f"log must be compact or full, got {params['log']!r}")
    if params["device_model"] not in ("separate", "shared"):
        raise ValueError(f"device_model must be separate or shared, got {params['device_model']!r}")
    _qos(params["qos"])
    _image_type(params["image_topic"], params["image_type"])
    data: dict[str, Any] = {}
    if params["config"]:
        from heedful.config import load_config_file

        data = load_config_file(params["config"])
    config = config_from_data(data)
    resolve_modules(params["modules"] or None, params["pose"])  # checked before anything is built
    live_policy(params["policy"])
    objective = resolve_objective(params["objective"])
    claim(params["out"], "run", bool(params["exist_ok"]), dry_run=True)
    pipeline, _relevance, reader = build_loop(
        config, detector=params["detector"], pose=params["pose"], modules=params["modules"] or None,
        models_dir=params["models_dir"] or None, device=params["device"], policy=params["policy"],
        objective=objective,
    )  # fmt: skip
    out = claim(Path(params["out"]), "run", bool(params["exist_ok"]))
    return pipeline, out, (reader.stop if reader is not None else lambda: None)


def results_from_message(text: str) -> dict[str, Any]:
    """A ``~/results`` message's JSON as a dict (for subscribers written in Python)."""
    return dict(json.loads(text))
