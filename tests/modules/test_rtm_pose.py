"""RtmWholeBody on tiny ONNX models built here (no RTMW weights offline) with known SimCC peaks.

Two graphs: a *constant* model whose outputs are fixed initializers (plus 0 x mean(input), so the
input is used) with one peak per keypoint at a known bin and value, which pins down decoding; and
a *dot* model whose SimCC profiles are the per-column / per-row maxima of the channel-summed input
(upsampled x2 by a matrix), so the argmax follows a bright dot through the warp: that checks the
preprocessing geometry and the decoding end to end.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from heedful.layouts import COCO17, COCO_WHOLEBODY133
from heedful.modules.rtm_pose import (
    RtmWholeBody,
    box_center_scale,
    fix_aspect_ratio,
    simcc_maximum,
    warp_matrix,
)
from heedful.types import Frame

onnx = pytest.importorskip("onnx", reason="building the test models needs the 'onnx' package (dev extra)")
cv2 = pytest.importorskip("cv2")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

RATIO = 2


def _save(path: Path, nodes: list, inits: list, k: int, h: int, w: int) -> Path:
    graph = helper.make_graph(
        nodes,
        "rtm_test",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, h, w])],
        [
            helper.make_tensor_value_info("simcc_x", TensorProto.FLOAT, [1, k, w * RATIO]),
            helper.make_tensor_value_info("simcc_y", TensorProto.FLOAT, [1, k, h * RATIO]),
        ],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def constant_model(path: Path, cx: np.ndarray, cy: np.ndarray, h: int = 256, w: int = 192) -> Path:
    k = cx.shape[1]
    inits = [
        numpy_helper.from_array(cx.astype(np.float32), "cx"),
        numpy_helper.from_array(cy.astype(np.float32), "cy"),
        numpy_helper.from_array(np.zeros(1, np.float32), "zero"),
        numpy_helper.from_array(np.array([1, 1, 1], np.int64), "shape3"),
    ]
    nodes = [
        helper.make_node("ReduceMean", ["input"], ["m4"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Reshape", ["m4", "shape3"], ["m"]),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["cx", "z"], ["simcc_x"]),
        helper.make_node("Add", ["cy", "z"], ["simcc_y"]),
    ]
    return _save(path, nodes, inits, k, h, w)


def dot_model(path: Path, k: int, h: int = 256, w: int = 192) -> Path:
    up = lambda n: np.repeat(np.eye(n, dtype=np.float32), RATIO, axis=1)  # noqa: E731  bin 2i <- pixel i
    inits = [
        numpy_helper.from_array(np.array([1], np.int64), "ch"),
        numpy_helper.from_array(up(w), "ux"),
        numpy_helper.from_array(up(h), "uy"),
        numpy_helper.from_array(np.array([1, k, w * RATIO], np.int64), "sx"),
        numpy_helper.from_array(np.array([1, k, h * RATIO], np.int64), "sy"),
    ]
    nodes = [
        helper.make_node("ReduceSum", ["input", "ch"], ["s"], keepdims=1),  # (1, 1, H, W)
        helper.make_node("ReduceMax", ["s"], ["px"], axes=[2], keepdims=0),  # (1, 1, W)
        helper.make_node("ReduceMax", ["s"], ["py"], axes=[3], keepdims=0),  # (1, 1, H)
        helper.make_node("MatMul", ["px", "ux"], ["xs"]),
        helper.make_node("MatMul", ["py", "uy"], ["ys"]),
        helper.make_node("Expand", ["xs", "sx"], ["simcc_x"]),
        helper.make_node("Expand", ["ys", "sy"], ["simcc_y"]),
    ]
    return _save(path, nodes, inits, k, h, w)


def peaks(k: int, length: int, bins: np.ndarray, values: np.ndarray) -> np.ndarray:
    out = np.full((1, k, length), -5.0, np.float32)
    out[0, np.arange(k), bins] = values
    return out


def rtmlib_warp(center: np.ndarray, scale: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """rtmlib ``get_warp_matrix(rot=0)``: centre, centre + (0, -w/2), and the 3rd point obtained by
    turning (first - second) by 90 degrees about the second, mapped by ``cv2.getAffineTransform``."""

    def three(a: np.ndarray, half_w: float) -> np.ndarray:
        b = a + [0.0, -half_w]
        d = a - b
        return np.float32([a, b, b + [-d[1], d[0]]])

    w, h = size
    return cv2.getAffineTransform(three(center, scale[0] / 2), three(np.array([w / 2, h / 2]), w / 2))


def expected_xy(loc_bins: np.ndarray, box: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Invert rtmlib's own 3-point warp at ``loc_bins / 2`` (input pixels)."""
    center, scale = box_center_scale(box, 1.25)
    inv = cv2.invertAffineTransform(rtmlib_warp(center, fix_aspect_ratio(scale, size), size))
    pts = loc_bins / RATIO
    return pts @ inv[:, :2].T + inv[:, 2]


def test_warp_matrix_equals_rtmlib_three_point_construction() -> None:
    for box in (np.array([50.0, 20, 150, 320]), np.array([10.0, 40, 410, 140])):
        center, scale = box_center_scale(box)
        scale = fix_aspect_ratio(scale, (192, 256))
        ours = warp_matrix(center, scale, (192, 256))
        np.testing.assert_allclose(ours, rtmlib_warp(center, scale, (192, 256)), atol=1e-4)


def test_box_center_scale_and_aspect_fix_by_hand() -> None:
    center, scale = box_center_scale(np.array([50.0, 20, 150, 320]))
    np.testing.assert_allclose(center, [100, 170])
    np.testing.assert_allclose(scale, [125, 375])
    np.testing.assert_allclose(fix_aspect_ratio(scale, (192, 256)), [281.25, 375])  # taller: widen
    np.testing.assert_allclose(fix_aspect_ratio(np.array([500.0, 125]), (192, 256)), [500, 500 / 0.75])


def test_simcc_maximum_takes_the_smaller_max_and_marks_nonpositive_missing() -> None:
    sx = np.array([[0.1, 0.8, 0.2], [-0.3, -0.1, -0.2]], np.float32)
    sy = np.array([[0.5, 0.1, 1.7], [0.9, 0.0, 0.1]], np.float32)
    locs, vals = simcc_maximum(sx[None], sy[None])
    np.testing.assert_allclose(vals, [0.8, -0.1], rtol=1e-6)
    np.testing.assert_array_equal(locs, [[1, 2], [-1, -1]])


@pytest.mark.parametrize("k,layout", [(133, COCO_WHOLEBODY133), (17, COCO17)])
def test_constant_peaks_decode_through_the_inverse_affine(tmp_path: Path, k: int, layout) -> None:
    rng = np.random.default_rng(k)
    bx, by = rng.integers(0, 384, k), rng.integers(0, 512, k)
    vx, vy = rng.uniform(0.05, 1.6, k), rng.uniform(0.05, 1.6, k)
    vx[0] = -0.5  # keypoint 0: rtmlib's "missing" (score <= 0)
    path = constant_model(tmp_path / f"k{k}.onnx", peaks(k, 384, bx, vx), peaks(k, 512, by, vy))
    model = RtmWholeBody(path)
    assert model.layout is layout and model.name == "pose" and model.backend == f"rtm:k{k}.onnx"
    assert model.input_size == (192, 256)

    image = np.zeros((360, 480, 3), np.uint8)
    box = np.array([50.0, 20, 150, 320])
    poses = model(Frame(0, 0.0, image), box[None])
    assert poses.layout is layout and poses.xy.shape == (1, k, 2)
    locs = np.stack([bx, by], axis=1).astype(np.float64)
    locs[0] = -1.0
    np.testing.assert_allclose(poses.xy[0], expected_xy(locs, box, (192, 256)), atol=1e-3)
    raw = np.minimum(vx, vy)
    np.testing.assert_allclose(model.last_scores, raw, rtol=1e-5)
    np.testing.assert_allclose(poses.confidence[0], np.clip(raw, 0, 1), rtol=1e-5)
    assert poses.confidence[0, 0] == 0.0 and poses.confidence.max() == 1.0  # some scores were > 1
    # every bin maps inside the padded, aspect-fixed box (281.25 x 375 around (100, 170))
    assert np.all(np.abs(poses.xy[0, 1:] - [100, 170]) <= [281.25 / 2, 375 / 2])


def _dot_image(shape: tuple[int, int], x0: int, y0: int) -> np.ndarray:
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    blob = 255.0 * np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * 3.0**2))
    return np.repeat(np.round(blob).astype(np.uint8)[:, :, None], 3, axis=2)


@pytest.mark.parametrize("h,w", [(256, 192), (384, 288)])
@pytest.mark.parametrize(
    "box,dot",
    [
        ((50.0, 20.0, 150.0, 320.0), (120, 90)),  # tall box: the width is widened
        ((20.0, 150.0, 420.0, 260.0), (300, 200)),  # wide box: the height is widened
        ((-40.0, -30.0, 90.0, 200.0), (30, 40)),  # box partly outside the image
    ],
)
def test_dot_is_found_where_it_is_in_the_image(tmp_path: Path, h: int, w: int, box, dot) -> None:
    model = RtmWholeBody(dot_model(tmp_path / "dot.onnx", 17, h, w))
    assert model.input_size == (w, h) and model.layout is COCO17
    xy, conf = model._estimate_one(_dot_image((360, 480), *dot), np.array(box))
    _, scale = box_center_scale(np.array(box))
    px = fix_aspect_ratio(scale, (w, h))[0] / w  # image pixels per input pixel
    np.testing.assert_allclose(xy, np.tile(dot, (17, 1)), atol=px + 0.5)
    assert np.all((conf >= 0) & (conf <= 1))


def test_bgr_channels_reverse_the_image(tmp_path: Path) -> None:
    rgb = RtmWholeBody(dot_model(tmp_path / "d.onnx", 17))
    bgr = RtmWholeBody(dot_model(tmp_path / "d.onnx", 17), channels="bgr")
    image = np.zeros((100, 80, 3), np.uint8)
    image[..., 0] = 200
    box = np.array([0.0, 0, 80, 100])
    np.testing.assert_array_equal(bgr.preprocess(image, box)[0], rgb.preprocess(image[:, :, ::-1], box)[0])
    with pytest.raises(ValueError, match="channels"):
        RtmWholeBody(tmp_path / "d.onnx", channels="hsv")


def test_unknown_keypoint_count_and_layout_mismatch(tmp_path: Path) -> None:
    path = constant_model(tmp_path / "k21.onnx", peaks(21, 384, np.zeros(21, int), np.ones(21)),
                          peaks(21, 512, np.zeros(21, int), np.ones(21)))  # fmt: skip
    with pytest.raises(ValueError, match="K=21"):
        RtmWholeBody(path)
    with pytest.raises(ValueError, match="K=17 keypoints but layout 'coco_wholebody133'"):
        RtmWholeBody(dot_model(tmp_path / "k17.onnx", 17), layout="coco_wholebody133")
    assert RtmWholeBody(tmp_path / "k17.onnx", layout="coco17").layout is COCO17


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    missing = tmp_path / "nope" / "rtmw-x.onnx"
    with pytest.raises(FileNotFoundError, match="rtmw-x.onnx"):
        RtmWholeBody(missing)
    with pytest.raises(FileNotFoundError, match="--detector"):
        RtmWholeBody(f"{tmp_path}/det.onnx,{missing}")


def test_registry_builds_it(tmp_path: Path) -> None:
    from heedful.modules.registry import build_pose

    pose = build_pose(f"rtm:{dot_model(tmp_path / 'wb.onnx', 133)}")
    assert isinstance(pose, RtmWholeBody) and pose.layout is COCO_WHOLEBODY133
