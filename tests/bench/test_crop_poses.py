"""Real pose outputs in replay (heedful.bench.crop_poses): snapped boxes, the SQLite crop cache and
ModelPose, with a deterministic fake pose model that counts its calls."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hand_traces import make_trace, pose_in

import heedful.bench.run as bench_run
from heedful.bench.costs import CostProfile
from heedful.bench.crop_poses import SNAP_STEP, CropPoseCache, ModelPose, snap_box
from heedful.bench.trace import Trace, record_trace
from heedful.io.sources import ArraySource
from heedful.layouts import COCO17, MEDIAPIPE33, KeypointLayout
from heedful.modules.base import PoseModule
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.types import Frame

K = COCO17.num_keypoints


def _cxcywh(xyxy: np.ndarray) -> np.ndarray:
    x1, y1, x2, y2 = np.asarray(xyxy, float)
    return np.array([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1])


def _box(cx: float, cy: float, w: float, h: float) -> np.ndarray:
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])


# -- snap_box -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("step", [SNAP_STEP, 0.1])
def test_a_box_moved_by_less_than_a_quarter_cell_keeps_its_key(step: float) -> None:
    key, snapped = snap_box(np.array([103.0, 47.0, 171.0, 250.0]), step)
    assert snap_box(snapped, step)[0] == key  # a snapped box is on the grid: it snaps to itself
    np.testing.assert_allclose(snap_box(snapped, step)[1], snapped, rtol=0, atol=1e-9)
    cx, cy, w, h = _cxcywh(snapped)
    for fx, fy in [(0.24, 0.0), (0.0, -0.24), (-0.24, 0.24), (0.1, -0.2)]:
        moved = snapped + np.array([fx * step * w, fy * step * h] * 2)
        assert snap_box(moved, step)[0] == key
    # one cell away on either axis, or one size step bigger: another key
    for d in ([step * w, 0.0], [0.0, step * h], [-step * w, 0.0]):
        assert snap_box(snapped + np.array(d * 2), step)[0] != key
    assert snap_box(_box(cx, cy, w * (1 + step), h), step)[0] != key
    assert snap_box(_box(cx, cy, w, h * (1 + step)), step)[0] != key


def test_keys_differ_across_cells_and_match_within_one() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        w, h = rng.uniform(20, 300, 2)
        cx, cy = rng.uniform(0, 640, 2)
        key, snapped = snap_box(_box(cx, cy, w, h))
        kw, kh, kx, ky = key
        g = math.log1p(SNAP_STEP)
        ws, hs = math.exp(kw * g), math.exp(kh * g)
        # the key is the cell: sizes on the geometric grid, the centre on a grid of step * size
        np.testing.assert_allclose(_cxcywh(snapped), [kx * SNAP_STEP * ws, ky * SNAP_STEP * hs, ws, hs])
        assert snap_box(snapped + [SNAP_STEP * ws, 0, SNAP_STEP * ws, 0])[0] == (kw, kh, kx + 1, ky)
        assert snap_box(snapped + [0, -SNAP_STEP * hs, 0, -SNAP_STEP * hs])[0] == (kw, kh, kx, ky - 1)


def test_the_snapped_box_is_within_half_a_step() -> None:
    rng = np.random.default_rng(7)
    for _ in range(500):
        w, h = rng.uniform(5, 400, 2)
        box = _box(*rng.uniform(-50, 700, 2), w, h)
        _, snapped = snap_box(box)
        cx, cy, ws, hs = _cxcywh(snapped)
        # sizes within step / 2 of the box's (a geometric grid of ratio 1 + step: sqrt(1.05) - 1)
        assert abs(ws - w) <= SNAP_STEP / 2 * w and abs(hs - h) <= SNAP_STEP / 2 * h
        # the centre within step / 2 of the snapped size (its cell's half-width)
        assert abs(cx - (box[0] + box[2]) / 2) <= SNAP_STEP / 2 * ws + 1e-9
        assert abs(cy - (box[1] + box[3]) / 2) <= SNAP_STEP / 2 * hs + 1e-9
    key, snapped = snap_box(np.array([10.0, 10.0, 10.4, 10.2]))  # under 1 px: snapped as 1 px
    assert key[:2] == (0, 0) and _cxcywh(snapped)[2:] == pytest.approx([1.0, 1.0])


def test_the_centre_is_within_2_6_percent_of_the_boxs_own_size() -> None:
    g = math.log1p(SNAP_STEP)
    w = math.exp((40 - 0.499) * g)  # rounds up to size step 40: the snapped box is 2.5 % larger
    ws = math.exp(40 * g)
    cx = (100 + 0.499) * SNAP_STEP * ws  # just short of the middle between two centre cells
    _, snapped = snap_box(_box(cx, 100.0, w, w))
    # the centre's cell is step * the snapped size, up to 1.025 times the box's: off by up to 2.56 %
    off = abs(_cxcywh(snapped)[0] - cx)
    assert SNAP_STEP / 2 * w < off <= 0.026 * w


# -- the cache --------------------------------------------------------------------------------------


def _pose(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 640, (K, 2)), rng.uniform(0, 1, K)


def test_the_cache_round_trips_float32_and_counts(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "poses.sqlite"  # the folder is made
    cache = CropPoseCache(path, K)
    xy, conf = _pose(0)
    key = (3, 4, -5, 6)
    assert cache.get(0, key) is None
    cache.put(0, key, xy, conf)
    got = cache.get(0, key)
    assert got is not None
    gxy, gconf = got
    assert gxy.shape == (K, 2) and gconf.shape == (K,) and gxy.dtype == np.float64
    np.testing.assert_array_equal(gxy, xy.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(gconf, conf.astype(np.float32).astype(np.float64))
    assert not np.array_equal(gxy, xy)  # stored as float32: the bits a cached run returns
    assert cache.get(1, key) is None and cache.get(0, (3, 4, -5, 7)) is None  # keyed by frame and box
    cache.put(0, key, xy + 1, conf)  # replaced, not duplicated
    got = cache.get(0, key)
    assert got is not None
    np.testing.assert_array_equal(got[0], (xy + 1).astype(np.float32))
    assert (cache.hits, cache.misses) == (2, 3)
    cache.close()


def test_two_writers_share_the_cache_without_waiting(tmp_path: Path) -> None:
    """A bench's workers write one cache file at once (heedful.bench.pool): each output is
    committed as stored, so no writer holds the lock across a replay (one that did made the other
    fail with 'database is locked' after the connection's timeout)."""
    path = tmp_path / "poses.sqlite"
    a, b = CropPoseCache(path, K), CropPoseCache(path, K)
    xy, conf = _pose(0)
    a.put(0, (1, 1, 1, 1), xy, conf)  # no commit() between: a replay in progress
    b.put(0, (2, 2, 2, 2), xy, conf)
    assert b.get(0, (1, 1, 1, 1)) is not None and a.get(0, (2, 2, 2, 2)) is not None
    a.close(), b.close()


def test_the_cache_persists_across_instances(tmp_path: Path) -> None:
    path = tmp_path / "poses.sqlite"
    first = CropPoseCache(path, K)
    poses = {k: _pose(k) for k in range(3)}
    for k, (xy, conf) in poses.items():
        first.put(k, (k, 0, 0, 0), xy, conf)
    first.close()
    second = CropPoseCache(path, K)
    assert (second.hits, second.misses) == (0, 0)  # counts are per instance
    for k, (xy, conf) in poses.items():
        got = second.get(k, (k, 0, 0, 0))
        assert got is not None
        np.testing.assert_array_equal(got[0], xy.astype(np.float32))
        np.testing.assert_array_equal(got[1], conf.astype(np.float32))
    assert second.get(0, (1, 0, 0, 0)) is None
    assert (second.hits, second.misses) == (3, 1)
    second.close()


# -- ModelPose --------------------------------------------------------------------------------------


class FakePose(PoseModule):
    """Deterministic, counting: keypoints at thirds of the box it is given (not float32 numbers),
    offset by the image's first pixel; one confidence above 1 (clipped by ModelPose)."""

    backend = "fake"
    built = 0

    def __init__(self, layout: KeypointLayout = COCO17) -> None:
        super().__init__(prior_ms=1.0, warmup=0)
        self.layout = layout
        self.boxes: list[tuple[float, ...]] = []
        FakePose.built += 1

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.boxes.append(tuple(float(v) for v in box))
        k = self.layout.num_keypoints
        rel = (np.arange(k * 2).reshape(k, 2) % 3 + 1) / 3.0
        xy = box[:2] + rel * (box[2:] - box[:2]) + float(image[0, 0, 0]) / 7.0
        conf = np.full(k, 2.0 / 3.0)
        conf[0] = 1.3
        return xy, conf


def _trace(layout: str | None = "coco17") -> Trace:
    a = (0.0, 0.0, 100.0, 200.0)
    crops = [(a, 1, *pose_in(a))] if layout is not None else []
    return make_trace([{"dets": [(a, 0.9, "person")], "crops": crops}] * 3, layout=layout)


def _frame(index: int) -> Frame:
    image = np.full((240, 320, 3), 10 * (index + 1), dtype=np.uint8)
    return Frame(index, index / 10.0, image, "test")


B1 = snap_box(np.array([40.0, 30.0, 100.0, 170.0]))[1]  # on the grid: a nudge keeps its cell
B2 = snap_box(np.array([150.0, 60.0, 190.0, 150.0]))[1]
# (frame, boxes): B1 nudged by 0.2 px (< a quarter of its 3-px cell) is the same crop; frame 1's B1
# another one
REQUESTS = [(0, [B1, B1 + 0.2, B2]), (1, [B1]), (0, [B2]), (2, [B2, B1])]
DISTINCT = {(0, "B1"), (0, "B2"), (1, "B1"), (2, "B1"), (2, "B2")}


class Factory:
    def __init__(self, layout: KeypointLayout = COCO17) -> None:
        self.layout, self.models = layout, []

    def __call__(self) -> FakePose:
        model = FakePose(self.layout)
        self.models.append(model)
        return model

    @property
    def calls(self) -> int:
        return sum(len(m.boxes) for m in self.models)


def _serve(module: ModelPose) -> list[Any]:
    out = []
    for index, boxes in REQUESTS:
        poses = module(_frame(index), np.array(boxes), np.arange(len(boxes)))
        out.append((poses.xy, poses.confidence, poses.box))
    return out


def test_model_pose_calls_the_model_once_per_crop_and_caches_it(tmp_path: Path) -> None:
    trace = _trace()
    cache = CropPoseCache(tmp_path / "poses.sqlite", K)
    factory = Factory()
    first = ModelPose(trace, factory, cache, cost_ms=12.5)
    assert factory.models == []  # built on first need
    out1 = _serve(first)
    assert len(factory.models) == 1 and factory.calls == len(DISTINCT)
    assert (cache.hits, cache.misses) == (2, 5)  # B1 + 0.2 on frame 0, then B2 on frame 0 again
    # the model saw the snapped boxes, never the policy's
    assert factory.models[0].boxes[0] == tuple(snap_box(B1)[1])
    assert all(snap_box(np.array(b))[1].tolist() == list(b) for b in factory.models[0].boxes)
    # the policy's boxes are kept on the poses
    np.testing.assert_array_equal(out1[0][2], np.array([B1, B1 + 0.2, B2]))
    # a cached crop gives the first run's bits: B1 and B1 + 0.2 on frame 0
    xy, conf, _ = out1[0]
    assert xy[0].tobytes() == xy[1].tobytes() and conf[0].tobytes() == conf[1].tobytes()
    assert conf[0][0] == 1.0  # clipped
    assert xy[0].tobytes() != out1[1][0][0].tobytes()  # another frame, another image: another pose
    cache.commit()

    # a second replay of the same requests (a new module, a new model factory): no model at all
    again = Factory()
    second = ModelPose(trace, again, cache, cost_ms=12.5)
    out2 = _serve(second)
    assert again.models == [] and again.calls == 0
    assert (cache.hits, cache.misses) == (2 + 7, 5)
    for (xy1, c1, _), (xy2, c2, _) in zip(out1, out2, strict=True):
        assert xy1.tobytes() == xy2.tobytes() and c1.tobytes() == c2.tobytes()
    cache.close()

    # the same from another instance on the file: persisted
    reopened = CropPoseCache(tmp_path / "poses.sqlite", K)
    out3 = _serve(ModelPose(trace, again, reopened))
    assert again.calls == 0 and reopened.misses == 0
    assert all(a[0].tobytes() == b[0].tobytes() for a, b in zip(out1, out3, strict=True))
    reopened.close()


def test_model_pose_reuses_a_built_model(tmp_path: Path) -> None:
    cache = CropPoseCache(tmp_path / "poses.sqlite", K)
    factory = Factory()
    model = FakePose()
    module = ModelPose(_trace(), factory, cache, model=model)
    module(_frame(0), np.array([B1]))
    assert factory.models == [] and len(model.boxes) == 1 and module.model is model
    cache.close()


def test_model_pose_costs_are_fixed(tmp_path: Path) -> None:
    cache = CropPoseCache(tmp_path / "poses.sqlite", K)
    module = ModelPose(_trace(), Factory(), cache, cost_ms=12.5)
    assert module.cost.fixed and module.cost_ms == 12.5
    assert module.run_ms(0, np.zeros((3, 4))) == pytest.approx(37.5)
    assert module.run_ms(5, B1) == pytest.approx(12.5)
    assert module.run_ms(0, np.zeros((0, 4))) == 0.0
    _serve(module)  # measured times do not move the estimate
    assert module.cost_ms == 12.5
    nominal = ModelPose(_trace(), Factory(), cache)  # no profile: the trace's median crop time
    assert nominal.run_ms(0, np.zeros((2, 4))) == pytest.approx(2 * 20.0)
    cache.close()


def test_model_pose_refuses_a_layout_mismatch(tmp_path: Path) -> None:
    cache = CropPoseCache(tmp_path / "poses.sqlite", K)
    module = ModelPose(_trace(), Factory(MEDIAPIPE33), cache)
    with pytest.raises(ValueError, match="layout 'mediapipe33', the trace 'coco17'"):
        module(_frame(0), np.array([B1]))
    with pytest.raises(ValueError, match="no pose module"):
        ModelPose(_trace(layout=None), Factory(), cache)
    cache.close()


# -- in the bench -----------------------------------------------------------------------------------

FPS = 30.0
SECONDS = 1.0
COSTS = CostProfile(detector=30.0, pose=30.0, loop=1.0, jitter=0.15, about="test")


class CountingTruthPose(TruthPose):
    calls = 0

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        CountingTruthPose.calls += 1
        return super()._estimate_one(image, box)


def test_the_bench_shares_one_model_and_one_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    actors = [Actor("person", (20, 40), (40, 90), velocity=(60, 0)), Actor("person", (220, 60), (36, 80))]
    scene = SyntheticScene(width=320, height=240, fps=FPS, actors=actors)
    frames = list(scene.frames(SECONDS))
    source = ArraySource([(f.t, f.image) for f in frames], source_fps=FPS, name="crops")
    trace = record_trace(source, TruthDetector(scene), TruthPose(scene), progress=False)
    monkeypatch.setattr(bench_run, "frames_of", lambda _trace: iter(frames))
    built: list[CountingTruthPose] = []

    def factory() -> CountingTruthPose:
        built.append(CountingTruthPose(scene))
        return built[-1]

    path = tmp_path / "crops.sqlite"

    def bench() -> dict[str, Any]:
        clip, _ = bench_run.bench_trace(
            trace, ["interval-3", "parallel"], {}, costs=COSTS, seeds=2, pose_factory=factory,
            pose_cache=path, frontier=False,
        )  # fmt: skip
        return clip

    CountingTruthPose.calls = 0
    clip = bench()
    assert clip["pose_outputs"] == "model" and len(built) == 1  # built once for every replay
    cache = clip["measured"]["pose_cache"]
    assert cache["file"] == str(path) and cache["misses"] == CountingTruthPose.calls > 0
    assert cache["hits"] > 0  # the second seed (and the other policy) reuse the crops
    calls = CountingTruthPose.calls
    again = bench()  # a later run on the same cache file: no model run, the same figures
    assert CountingTruthPose.calls == calls and len(built) == 1
    assert again["measured"]["pose_cache"]["misses"] == 0
    clip.pop("measured"), again.pop("measured")
    assert json.dumps(clip, sort_keys=True) == json.dumps(again, sort_keys=True)
