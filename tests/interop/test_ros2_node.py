"""``heedful ros2`` with real nodes: a publisher playing a real clip, the heedful node in its own
process, a subscriber checking one result per processed frame with the input's stamps.

Each test run picks its own ROS_DOMAIN_ID, so runs side by side do not hear each other; discovery
stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="the ros extra: bash scripts/install-extras.sh ros")

from heedful.interop.images import image_to_array, rgb_to_image_fields  # noqa: E402
from heedful.interop.ros2_node import RosImageSource, decisions_message  # noqa: E402
from heedful.io.sinks import read_jsonl  # noqa: E402
from heedful.io.sources import open_source  # noqa: E402

pytestmark = pytest.mark.slow


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return env


def _wait(predicate, what: str, limit_s: float = 240.0, spin=None) -> None:
    """Wait for a condition of the ROS graph (a liveness bound for a hung child, not a timing test)."""
    end = time.monotonic() + limit_s
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"gave up waiting for {what}")
        if spin is not None:
            spin()
        time.sleep(0.05)


def test_clip_through_the_node_gives_one_result_per_processed_frame(
    shared_data: Path, tmp_path: Path
) -> None:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    domain = random.randint(1, 200)
    env = _env(domain)
    out = tmp_path / "node"
    node_proc = subprocess.Popen(
        [sys.executable, "-m", "heedful.cli", "ros2", "--ros-args", "-p", "image_topic:=/camera/image_raw",
         "-p", f"out:={out}", "-p", "policy:=interval-3", "-p", "pose:=body", "-p", "idle_timeout_s:=4.0",
         "-p", "annotated:=true", "-p", "qos:=reliable"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("clip_player", context=context)
    results: list[dict] = []
    decisions: list[dict] = []
    annotated: list[tuple[int, np.ndarray]] = []
    node.create_subscription(String, "/heedful/results", lambda m: results.append(json.loads(m.data)), 50)
    node.create_subscription(String, "/heedful/decisions", lambda m: decisions.append(json.loads(m.data)), 50)

    def on_annotated(m) -> None:
        annotated.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, image_to_array(m)))

    node.create_subscription(Image, "/heedful/annotated", on_annotated, 10)
    try:  # a full ROS install has it; scripts/install-extras.sh ros builds it for the PyPI wheels
        from vision_msgs.msg import Detection2DArray
    except ImportError:
        Detection2DArray = None
    detections: list = []
    if Detection2DArray is not None:
        node.create_subscription(Detection2DArray, "/heedful/detections", detections.append, 50)
    # reliable on both ends, so that every image reaches the node (best effort loses large images
    # over DDS even on one machine); what the node has no time for it drops itself, counted
    pub = node.create_publisher(
        Image, "/camera/image_raw", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:

        def node_up() -> bool:
            if node_proc.poll() is not None:  # it stopped at start-up: say why now, not after a wait
                raise AssertionError(
                    f"the heedful node exited {node_proc.returncode}: {node_proc.communicate()[1]}"
                )
            return pub.get_subscription_count() > 0 and node.count_publishers("/heedful/results") > 0

        _wait(node_up, "the heedful node", spin=lambda: executor.spin_once(timeout_sec=0.05))
        time.sleep(1.0)  # the node's models load after it subscribes; its first frames may be dropped anyway
        stamps: list[int] = []
        base = 1_700_000_000 * 10**9 + 123_456_789  # a stamp far from the node's clock: taken from the header
        with open_source(shared_data / "clips" / "bottles-hand.mp4") as clip:
            for frame in clip:
                if frame.index >= 40:
                    break
                msg = Image()
                stamp = base + round(frame.t * 1e9)
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
                msg.header.frame_id = "camera"
                fields = rgb_to_image_fields(frame.image)
                msg.height, msg.width, msg.encoding = fields["height"], fields["width"], "rgb8"
                msg.step, msg.data = fields["step"], fields["data"].tobytes()
                pub.publish(msg)
                stamps.append(stamp)
                end = time.monotonic() + 0.1  # 10 frames a second, spinning for the results meanwhile
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.01)
        _wait(lambda: node_proc.poll() is not None, "the node to stop on its idle timeout",
              spin=lambda: executor.spin_once(timeout_sec=0.05))  # fmt: skip
        # the last messages in flight: the node waited for them to be acknowledged before it went
        # (RosPublisher.close), so they are in this node's readers; take them all
        published = json.loads((out / "summary.json").read_text())["ros2"]["published"]
        wanted = [results, decisions] + ([detections] if Detection2DArray is not None else [])
        try:
            _wait(lambda: all(len(got) >= published for got in wanted), "the last messages", 30.0,
                  spin=lambda: executor.spin_once(timeout_sec=0.05))  # fmt: skip
        except AssertionError as exc:
            got_idx = [r["record"]["index"] for r in results]
            det_ns = [d.header.stamp.sec * 10**9 + d.header.stamp.nanosec for d in detections]
            raise AssertionError(
                f"{exc}: {published} published, got {[len(g) for g in wanted]}; result indices {got_idx}; "
                f"detections missing at {[i for i, st in enumerate(stamps) if st not in det_ns]}"
            ) from None
    finally:
        if node_proc.poll() is None:
            node_proc.terminate()
        _, err = node_proc.communicate(timeout=60)
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert node_proc.returncode == 0, err
    summary = json.loads((out / "summary.json").read_text())
    lines = read_jsonl(out / "frames.jsonl")
    processed = summary["frames"]
    assert summary["ros2"]["received"] == len(stamps)  # every image reached the node
    assert 0 < processed <= len(stamps)
    assert processed + summary["frames_dropped"] == len(stamps)
    assert len(results) == len(decisions) == processed == len(lines) == summary["ros2"]["published"]
    first = None
    for result, line, decision in zip(results, lines, decisions):
        header = result["header"]
        stamp = header["stamp"]["sec"] * 10**9 + header["stamp"]["nanosec"]
        assert stamp in stamps and header["frame_id"] == "camera"
        first = stamps[0] if first is None else first
        record = result["record"]
        assert record["index"] == line["index"]
        # the frame time is the header's, relative to the first image the node saw
        assert record["t"] == pytest.approx((stamp - first) / 1e9, abs=1e-6) or record["index"] > 0
        assert decision["header"] == header and decision["index"] == record["index"]
        assert set(decision["modules"]) == {"detector", "pose"}
    got = [r["header"]["stamp"]["sec"] * 10**9 + r["header"]["stamp"]["nanosec"] for r in results]
    assert got == sorted(got) and len(set(got)) == len(got)  # in order, each frame once
    t = [r["record"]["t"] for r in results]
    assert np.allclose(np.diff(t), np.diff(got) / 1e9, atol=1e-6)  # times from the headers, not the clock
    assert results[0]["record"]["ran"]  # the first frame runs the detector
    assert any(r["record"]["tracks"] for r in results)  # the bottles are found and tracked
    # the frame with the strip of module runs under it, as --video-out draws it
    # the boxes as vision_msgs: one array per frame, under the image's header, the tracks' boxes
    assert summary["ros2"]["detections_topic"] == (Detection2DArray is not None)
    assert len(detections) == (processed if Detection2DArray is not None else 0)
    for array, result in zip(detections, results):
        assert array.header.stamp.sec == result["header"]["stamp"]["sec"]
        assert array.header.stamp.nanosec == result["header"]["stamp"]["nanosec"]
        tracks = result["record"]["tracks"]
        assert [d.id for d in array.detections] == [str(t["id"]) for t in tracks]
        for d, track in zip(array.detections, tracks):
            x1, y1, x2, y2 = track["xyxy"]
            assert d.bbox.center.position.x == pytest.approx((x1 + x2) / 2)
            assert d.bbox.size_y == pytest.approx(y2 - y1)
            assert d.results[0].hypothesis.class_id == track["class"]
    assert annotated and annotated[0][1].shape[1:] == (640, 3) and annotated[0][1].shape[0] > 360
    import cv2

    cv2.imwrite(str(tmp_path / "annotated.png"), cv2.cvtColor(annotated[-1][1], cv2.COLOR_RGB2BGR))
    assert {s for s, _ in annotated} <= set(got)


def test_source_keeps_headers_until_published_and_drops_the_oldest_when_stalled() -> None:
    source = RosImageSource("/cam")
    image = np.zeros((4, 6, 3), np.uint8)
    for k in range(6):  # the runtime's reader is stalled: only the newest few wait
        source.put(1_000_000_000 + k * 50_000_000, "cam", image + k)
    assert source.received == 6 and source.overflow == 2
    frames = []
    source.end()
    for frame in source:
        frames.append(frame)
    assert [int(f.image[0, 0, 0]) for f in frames] == [2, 3, 4, 5]
    assert [round(f.t, 6) for f in frames] == [0.0, 0.05, 0.1, 0.15]
    assert source.header(1) == (1_150_000_000, "cam")
    assert source.header(0) == (0, "")  # forgotten with the later frame's


def test_idle_timeout_ends_the_stream() -> None:
    source = RosImageSource("/cam", idle_timeout_s=0.05)
    source.put(5, "cam", np.zeros((2, 2, 3), np.uint8))
    assert len(list(source)) == 1


def test_decisions_carry_gain_and_price_at_the_full_level() -> None:
    record = {
        "index": 3, "t": 0.1, "ran": ["detector"], "latency_ms": 12.5, "dropped_before": 1,
        "decisions": {
            "detector": {"run": True, "g1_reason": "", "gain": 0.8, "cost_ms": 20.0, "lambda": 0.025, "reward": 0.3},
            "pose": {"run": False, "why": "not worth its cost"},
        },
    }  # fmt: skip
    msg = decisions_message(record, {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "c"})
    assert msg["modules"]["detector"]["price"] == pytest.approx(0.5)
    assert msg["modules"]["detector"]["gain"] == 0.8
    assert msg["modules"]["pose"] == {"run": False, "why": "not worth its cost"}
    assert msg["dropped_before"] == 1 and msg["index"] == 3


def test_missing_out_is_refused_before_any_work(tmp_path: Path) -> None:
    env = _env(random.randint(1, 200))
    done = subprocess.run(
        [sys.executable, "-m", "heedful.cli", "ros2", "--ros-args", "-p", "qos:=reliable"],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 2
    assert "out is required" in done.stderr
    bad = subprocess.run(
        [sys.executable, "-m", "heedful.cli", "ros2", "--ros-args", "-p", f"out:={tmp_path / 'o'}", "-p", "qos:=fast"],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert bad.returncode == 2 and "qos must be sensor_data or reliable" in bad.stderr
    assert not (tmp_path / "o").exists()
