"""SceneAnalyzer: first frame, motion status of patches (Eq. 3), background hard trigger."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.scene.change import chi_square, histograms, luminance_diff
from heedful.scene.regions import SceneAnalyzer, SceneParams

H, W = 120, 160


def _texture(seed: int = 0, h: int = H, w: int = W) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


# explicit thresholds, so the tests do not depend on tuned defaults
BG_CR, BG_HIST = 0.15, 0.05


def _params(**kwargs: float) -> SceneParams:
    base = {"analysis_width": 0, "bg_change_ratio": BG_CR, "bg_hist_distance": BG_HIST}
    return SceneParams(**{**base, **kwargs})  # type: ignore[arg-type]


def _full_res() -> SceneAnalyzer:
    return SceneAnalyzer(_params())


def test_first_frame_is_new() -> None:
    a = _full_res()
    res = a.analyze(_texture(), np.array([[0, 0, 10, 10], [20, 20, 40, 40]]))
    assert res.first and res.bg_changed
    assert res.patch_cr.shape == (2,) and not res.moving.any()
    assert res.scale == 1.0


def test_size_change_counts_as_first() -> None:
    a = _full_res()
    a.analyze(_texture(), np.zeros((0, 4)))
    assert not a.analyze(_texture(), np.zeros((0, 4))).first
    assert a.analyze(_texture(h=60, w=80), np.zeros((0, 4))).first


def test_static_scene_nothing_moves() -> None:
    a = _full_res()
    img = _texture()
    boxes = np.array([[10, 10, 40, 50]])
    a.analyze(img, boxes)
    res = a.analyze(img.copy(), boxes)
    assert not res.first
    assert res.patch_cr[0] == 0.0 and not res.moving[0]
    assert res.bg_cr == 0.0 and res.bg_hist is None and not res.bg_changed  # histograms not needed
    eager = SceneAnalyzer(SceneParams(analysis_width=0, lazy_hist=False))
    eager.analyze(img, boxes)
    assert eager.analyze(img.copy(), boxes).bg_hist == 0.0


def test_histograms_are_skipped_only_when_they_cannot_fire_the_trigger() -> None:
    """The hard trigger is bg_cr > threshold AND bg_hist > threshold: lazily or not, the same frames
    fire; the histogram distance is computed whenever the change ratio passes."""
    rng = np.random.default_rng(5)
    lazy, eager = (
        SceneAnalyzer(SceneParams(analysis_width=0)),
        SceneAnalyzer(SceneParams(analysis_width=0, lazy_hist=False)),
    )
    img = _texture()
    for k in range(40):
        frame = img.copy()
        share = [0.0, 0.005, 0.02, 0.3][k % 4]
        frame[rng.random(frame.shape[:2]) < share] = rng.integers(0, 255, 3)
        boxes = np.array([[10, 10, 40, 50]])
        a, b = lazy.analyze(frame, boxes), eager.analyze(frame, boxes)
        assert a.bg_changed == b.bg_changed and a.bg_cr == b.bg_cr
        assert (a.bg_hist is None) == (a.bg_cr <= lazy.params.bg_change_ratio)
        if a.bg_hist is not None:
            assert a.bg_hist == pytest.approx(b.bg_hist, abs=1e-12)


def test_moving_patch_marked_moving_static_not() -> None:
    a = _full_res()
    bg = np.full((H, W, 3), 90, np.uint8)
    f0 = bg.copy()
    f0[20:50, 20:50] = 250  # a bright square that moves by 8 px
    f0[70:100, 100:130] = 10  # a dark square that stays
    f1 = bg.copy()
    f1[20:50, 28:58] = 250
    f1[70:100, 100:130] = 10
    boxes = np.array([[20, 20, 50, 50], [100, 70, 130, 100]], float)
    a.analyze(f0, boxes)
    res = a.analyze(f1, boxes)
    # moving square: 8 columns left uncovered of 30 -> CR = 8/30
    assert res.patch_cr[0] == pytest.approx(8 / 30)
    assert res.patch_cr[1] == 0.0
    np.testing.assert_array_equal(res.moving, [True, False])
    # the 8 newly covered columns 50..57 lie in the background
    bg_pixels = H * W - 2 * 30 * 30
    assert res.bg_cr == pytest.approx(8 * 30 / bg_pixels)
    assert not res.bg_changed


@pytest.mark.parametrize(("epsilon", "moving"), [(0.2, True), (0.3, False)])
def test_epsilon_threshold(epsilon: float, moving: bool) -> None:
    a = SceneAnalyzer(_params(epsilon=epsilon))
    f0 = np.zeros((H, W, 3), np.uint8)
    f1 = f0.copy()
    f1[0:10, 0:25] = 255  # 250 of 1000 pixels of the box change: CR = 0.25
    box = np.array([[0, 0, 100, 10]], float)
    a.analyze(f0, box)
    res = a.analyze(f1, box)
    assert res.patch_cr[0] == pytest.approx(0.25)
    assert bool(res.moving[0]) is moving


def test_whole_frame_change_sets_bg_changed() -> None:
    a = _full_res()
    a.analyze(np.full((H, W, 3), 30, np.uint8), np.array([[10, 10, 30, 30]]))
    res = a.analyze(_texture(5), np.array([[10, 10, 30, 30]]))
    assert res.bg_cr > 0.5 and res.bg_hist > BG_HIST and res.bg_changed


def test_hard_trigger_needs_both_cr_and_histogram() -> None:
    """Two noise images of the same distribution: nearly every pixel changes but the colour
    histograms agree, so the trigger (CR AND D_H, paper IV-A) stays off; new colours fire it."""
    a = _full_res()
    a.analyze(_texture(1), np.zeros((0, 4)))
    res = a.analyze(_texture(2), np.zeros((0, 4)))
    assert res.bg_cr > 0.9 and res.bg_hist < 0.01 and not res.bg_changed
    res = a.analyze((_texture(3) // 4).astype(np.uint8), np.zeros((0, 4)))  # a new, darker image
    assert res.bg_cr > 0.5 and res.bg_hist > BG_HIST and res.bg_changed


def test_small_change_does_not_set_bg_changed() -> None:
    a = _full_res()
    img = _texture()
    a.analyze(img, np.zeros((0, 4)))
    img2 = img.copy()
    img2[0:10, 0:10] = 255 - img2[0:10, 0:10]  # 100 of 19200 pixels
    res = a.analyze(img2, np.zeros((0, 4)))
    assert 0 < res.bg_cr < BG_CR and not res.bg_changed


def test_change_inside_boxes_is_not_background() -> None:
    a = _full_res()
    img = np.full((H, W, 3), 50, np.uint8)
    box = np.array([[0, 0, 100, 100]], float)
    a.analyze(img, box)
    img2 = img.copy()
    img2[:100, :100] = 255
    res = a.analyze(img2, box)
    assert res.patch_cr[0] == 1.0 and res.bg_cr == 0.0 and not res.bg_changed


def test_boxes_covering_the_frame_judge_the_whole_frame() -> None:
    a = _full_res()
    box = np.array([[-5, -5, W + 5, H + 5]], float)
    a.analyze(np.zeros((H, W, 3), np.uint8), box)
    res = a.analyze(_texture(), box)
    assert res.bg_cr > 0.5 and res.bg_changed


def test_box_outside_the_frame_masks_nothing() -> None:
    """A box entirely outside the image (negative coordinates) must not mask the background."""
    a = _full_res()
    img = _texture()
    a.analyze(img, np.zeros((0, 4)))
    img2 = img.copy()
    img2[:, : W // 2] = 255 - img2[:, : W // 2]
    ref = _full_res()
    ref.analyze(img, np.zeros((0, 4)))
    want = ref.analyze(img2, np.zeros((0, 4))).bg_cr
    for box in ([-30, -30, -10, -10], [-30, 10, -1, 50], [W + 10, 10, W + 40, 50]):
        a2 = _full_res()
        a2.analyze(img, np.zeros((0, 4)))
        res = a2.analyze(img2, np.array([box], float))
        assert res.bg_cr == pytest.approx(want), box
        assert res.patch_cr[0] == 0.0


def test_analysis_width_downscaling_keeps_boxes_consistent() -> None:
    big_h, big_w = 480, 640
    f0 = np.full((big_h, big_w, 3), 90, np.uint8)
    f0[100:300, 100:300] = 250
    f1 = np.full((big_h, big_w, 3), 90, np.uint8)
    f1[100:300, 140:340] = 250  # moved 40 px: 40/200 of the box uncovered
    boxes = np.array([[100, 100, 300, 300], [400, 300, 600, 460]], float)
    full = SceneAnalyzer(_params())
    small = SceneAnalyzer(_params(analysis_width=160))
    for a in (full, small):
        a.analyze(f0, boxes)
    r_full, r_small = full.analyze(f1, boxes), small.analyze(f1, boxes)
    assert r_small.scale == pytest.approx(160 / 640)
    assert r_full.patch_cr[0] == pytest.approx(0.2)
    assert r_small.patch_cr[0] == pytest.approx(0.2, abs=0.03)
    assert r_small.patch_cr[1] == 0.0
    np.testing.assert_array_equal(r_full.moving, r_small.moving)
    assert r_small.bg_cr == pytest.approx(r_full.bg_cr, abs=0.01)


def test_narrow_image_not_upscaled() -> None:
    a = SceneAnalyzer(SceneParams(analysis_width=320))
    assert a.analyze(_texture(), np.zeros((0, 4))).scale == 1.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"zeta": -1.0}, "zeta"),
        ({"zeta": 256.0}, "zeta"),
        ({"epsilon": 1.5}, "epsilon"),
        ({"bg_change_ratio": -0.1}, "bg_change_ratio"),
        ({"bg_hist_distance": 2.0}, "bg_hist_distance"),
        ({"hist_bins": 1}, "hist_bins"),
        ({"hist_bins": 257}, "hist_bins"),
        ({"analysis_width": -1}, "analysis_width"),
        ({"hist_stride": 0}, "hist_stride"),
    ],
)
def test_params_validation_names_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=f"SceneParams.{field}"):
        SceneParams(**kwargs)


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_background_histograms_on_the_stride_grid_are_exact(stride: int) -> None:
    """Whichever path counts them (whole frame, frame minus the foreground rectangle, masked), the
    background histograms equal a direct masked count on every ``stride``-th pixel."""
    rng = np.random.default_rng(stride)
    for _ in range(60):
        h, w = (int(v) for v in rng.integers(20, 90, 2))
        a = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        b = a.copy()
        b[rng.random((h, w)) < 0.3] = rng.integers(0, 255, 3)
        k = int(rng.integers(0, 4))
        corners = np.sort(rng.uniform(-10, max(h, w) + 10, (k, 2, 2)), axis=1)
        boxes = corners.transpose(0, 2, 1).reshape(k, 4)[:, [0, 2, 1, 3]]
        analyzer = SceneAnalyzer(SceneParams(analysis_width=0, hist_stride=stride, lazy_hist=False))
        analyzer.analyze(a, boxes)
        got = analyzer.analyze(b, boxes).bg_hist
        background = np.ones((h, w), bool)
        for x1, y1, x2, y2 in boxes:
            r1, r2 = int(min(h, max(0, np.floor(y1)))), int(min(h, max(0, np.ceil(y2))))
            c1, c2 = int(min(w, max(0, np.floor(x1)))), int(min(w, max(0, np.ceil(x2))))
            background[r1:r2, c1:c2] = False
        if not background.any():
            background[:] = True
        hs, ws = h // stride * stride, w // stride * stride
        grid = (slice(0, hs, stride), slice(0, ws, stride))
        want = chi_square(
            histograms(a[grid], 32, background[grid]), histograms(b[grid], 32, background[grid])
        )
        assert got == pytest.approx(want, abs=1e-12)


def test_change_ratios_equal_a_direct_masked_count() -> None:
    """Each box's CR (Eq. 2) and the background's CR equal direct counts over the box and over a
    full-frame background mask, whatever the boxes (overlapping, outside, covering the frame)."""
    rng = np.random.default_rng(7)
    for _ in range(80):
        h, w = (int(v) for v in rng.integers(10, 80, 2))
        a = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        b = a.copy()
        b[rng.random((h, w)) < rng.uniform(0, 0.6)] = rng.integers(0, 255, 3)
        k = int(rng.integers(0, 6))
        corners = np.sort(rng.uniform(-15, max(h, w) + 15, (k, 2, 2)), axis=1)
        boxes = corners.transpose(0, 2, 1).reshape(k, 4)[:, [0, 2, 1, 3]]
        analyzer = SceneAnalyzer(SceneParams(analysis_width=0))
        analyzer.analyze(a, boxes)
        got = analyzer.analyze(b, boxes)
        above = luminance_diff(a, b) > SceneParams().zeta
        background = np.ones((h, w), bool)
        want_cr = []
        for x1, y1, x2, y2 in boxes:
            r1, r2 = int(min(h, max(0, np.floor(y1)))), int(min(h, max(0, np.ceil(y2))))
            c1, c2 = int(min(w, max(0, np.floor(x1)))), int(min(w, max(0, np.ceil(x2))))
            patch = above[r1:r2, c1:c2]
            want_cr.append(patch.mean() if patch.size else 0.0)
            background[r1:r2, c1:c2] = False
        if not background.any():
            background[:] = True
        np.testing.assert_allclose(got.patch_cr, want_cr, rtol=1e-12, atol=0)
        assert got.bg_cr == pytest.approx(above[background].mean(), rel=1e-12, abs=0)
