"""Frame differencing (Eq. 1-2) and histogram distance against hand numbers and brute force."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heedful.scene.change import (
    LUMA,
    box_change_ratios,
    change_ratio,
    chi_square,
    histograms,
    luminance_diff,
)


def test_luma_coefficients() -> None:
    np.testing.assert_allclose(LUMA, [0.299, 0.587, 0.114], rtol=1e-6)


def test_luminance_diff_by_hand() -> None:
    prev = np.array([[[10, 20, 30], [255, 0, 0]], [[0, 0, 0], [100, 100, 100]]], np.uint8)
    cur = np.array([[[0, 50, 30], [0, 0, 0]], [[0, 0, 200], [100, 100, 100]]], np.uint8)
    # |dP| = (10, 30, 0), (255, 0, 0), (0, 0, 200), (0, 0, 0)
    expected = np.array([[0.299 * 10 + 0.587 * 30, 0.299 * 255], [0.114 * 200, 0.0]])
    out = luminance_diff(prev, cur)
    assert out.shape == (2, 2)
    np.testing.assert_allclose(out, expected, rtol=1e-5)
    np.testing.assert_allclose(luminance_diff(cur, prev), out)  # absolute: symmetric


def test_luminance_diff_no_uint8_wraparound() -> None:
    prev = np.full((1, 1, 3), 200, np.uint8)
    cur = np.full((1, 1, 3), 10, np.uint8)
    assert luminance_diff(prev, cur)[0, 0] == pytest.approx(190.0, rel=1e-5)


@pytest.mark.parametrize(
    ("zeta", "level", "expected"),
    [(25, 25, False), (25, 26, True), (25.5, 25, False), (25.5, 26, True), (0, 0, False), (0, 1, True)],
)
def test_change_is_strictly_greater_on_integer_and_float_differences(
    zeta: float, level: int, expected: bool
) -> None:
    grey = np.full((1, 1), level, np.uint8)
    assert change_ratio(grey, zeta) == float(expected)
    assert change_ratio(grey.astype(float), zeta) == float(expected)  # the same test on a float difference


def test_luminance_diff_shape_mismatch() -> None:
    with pytest.raises(ValueError, match="differ in shape"):
        luminance_diff(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 3, 3), np.uint8))


def test_change_ratio_by_hand() -> None:
    delta = np.array([[0.0, 30.0, 25.0], [26.0, 100.0, 1.0]])
    assert change_ratio(delta, 25.0) == pytest.approx(3 / 6)  # strictly greater: 25 is not a change
    mask = np.array([[True, True, True], [False, False, False]])
    assert change_ratio(delta, 25.0, mask) == pytest.approx(1 / 3)
    assert change_ratio(delta, 25.0, np.zeros_like(mask)) == 0.0
    assert change_ratio(np.zeros((0, 0)), 25.0) == 0.0


def _brute_cr(delta: np.ndarray, box: np.ndarray, zeta: float) -> float:
    h, w = delta.shape
    x1 = int(min(max(np.floor(box[0]), 0), w))
    y1 = int(min(max(np.floor(box[1]), 0), h))
    x2 = int(min(max(np.ceil(box[2]), 0), w))
    y2 = int(min(max(np.ceil(box[3]), 0), h))
    patch = delta[y1:y2, x1:x2]
    return float((patch > zeta).mean()) if patch.size else 0.0


def test_box_change_ratios_by_hand() -> None:
    delta = np.zeros((4, 6))
    delta[1:3, 1:3] = 50.0  # a 2x2 changed block
    boxes = np.array(
        [
            [1, 1, 3, 3],  # exactly the block: 1
            [0, 0, 4, 4],  # 4 of 16
            [3, 0, 6, 4],  # outside the block: 0
            [1.5, 1.5, 2.5, 2.5],  # fractional -> expanded to [1, 3) x [1, 3)
            [-5, -5, 1, 1],  # clipped to [0, 1) x [0, 1): 0
            [10, 10, 20, 20],  # outside the image: empty -> 0
        ],
        float,
    )
    np.testing.assert_allclose(box_change_ratios(delta, boxes, 25.0), [1, 0.25, 0, 1, 0, 0])
    assert box_change_ratios(delta, np.zeros((0, 4)), 25.0).shape == (0,)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    boxes=st.lists(
        st.tuples(st.floats(-20, 60), st.floats(-20, 60), st.floats(0, 40), st.floats(0, 40)),
        min_size=1,
        max_size=6,
    ),
    zeta=st.floats(0, 255),
)
def test_box_change_ratios_match_brute_force(seed: int, boxes: list, zeta: float) -> None:
    rng = np.random.default_rng(seed)
    delta = rng.uniform(0, 255, (37, 45)).astype(np.float32)
    b = np.array([[x, y, x + w, y + h] for x, y, w, h in boxes])
    got = box_change_ratios(delta, b, zeta)
    want = [_brute_cr(delta, box, zeta) for box in b]
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_histograms_normalised_and_masked() -> None:
    img = np.zeros((2, 2, 3), np.uint8)
    img[0, 0] = [255, 255, 255]
    hist = histograms(img, bins=4)
    np.testing.assert_allclose(hist.sum(axis=1), 1.0)
    np.testing.assert_allclose(hist[:, 0], 0.75)
    np.testing.assert_allclose(hist[:, 3], 0.25)
    mask = np.array([[True, False], [False, False]])
    np.testing.assert_allclose(histograms(img, 4, mask)[:, 3], 1.0)
    np.testing.assert_array_equal(histograms(img, 4, np.zeros((2, 2), bool)), 0.0)  # empty mask -> zeros


def test_chi_square_identical_and_disjoint() -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform(size=(3, 8))
    p /= p.sum(axis=1, keepdims=True)
    assert chi_square(p, p) == 0.0
    a = np.zeros((3, 4))
    b = np.zeros((3, 4))
    a[:, 0] = 1.0
    b[:, 3] = 1.0
    assert chi_square(a, b) == pytest.approx(1.0)


def test_chi_square_by_hand() -> None:
    # channel 0: p = (0.5, 0.5), q = (1, 0): 1/2 [0.25 / 1.5 + 0.25 / 0.5] = 1/3
    # channels 1, 2 identical: 0.  Mean over channels: 1/9
    p = np.array([[0.5, 0.5], [0.3, 0.7], [1.0, 0.0]])
    q = np.array([[1.0, 0.0], [0.3, 0.7], [1.0, 0.0]])
    assert chi_square(p, q) == pytest.approx(1 / 9)
    assert chi_square(q, p) == pytest.approx(1 / 9)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), bins=st.integers(2, 16))
def test_chi_square_in_unit_interval(seed: int, bins: int) -> None:
    rng = np.random.default_rng(seed)
    p = rng.uniform(size=(3, bins)) * (rng.uniform(size=(3, bins)) > 0.5)
    q = rng.uniform(size=(3, bins)) * (rng.uniform(size=(3, bins)) > 0.5)
    p[:, 0] += 1e-3
    q[:, -1] += 1e-3
    p /= p.sum(axis=1, keepdims=True)
    q /= q.sum(axis=1, keepdims=True)
    d = chi_square(p, q)
    assert 0.0 <= d <= 1.0 + 1e-12


@pytest.mark.parametrize("count", [1, 3, 12])
def test_box_change_ratios_count_each_box_few_or_many(count: int) -> None:
    """Slices (few boxes) and the integral image (many) give the same, brute-force ratios, and an
    empty or inverted box has ratio 0."""
    rng = np.random.default_rng(count)
    delta = rng.uniform(0, 60, (40, 50))
    corners = np.sort(rng.uniform(-5, 55, (count, 2, 2)), axis=1)
    boxes = corners.transpose(0, 2, 1).reshape(count, 4)[:, [0, 2, 1, 3]]
    boxes[0] = [30.0, 30.0, 10.0, 10.0]  # inverted
    got = box_change_ratios(delta, boxes, 25.0)
    for (x1, y1, x2, y2), cr in zip(boxes, got):
        r1, r2 = int(min(40, max(0, np.floor(y1)))), int(min(40, max(0, np.ceil(y2))))
        c1, c2 = int(min(50, max(0, np.floor(x1)))), int(min(50, max(0, np.ceil(x2))))
        patch = delta[r1:r2, c1:c2] > 25.0
        assert cr == pytest.approx(patch.mean() if patch.size else 0.0, abs=1e-12)
