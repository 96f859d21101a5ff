from __future__ import annotations

import math

import numpy as np
import pytest

from heedful.layouts import (
    COCO17,
    COCO_WHOLEBODY133,
    LAYOUTS,
    MEDIAPIPE33,
    MEDIAPIPE33_TO_COCO17,
    KeypointLayout,
    get_layout,
    oks,
    oks_matrix,
)

ALL = [COCO17, COCO_WHOLEBODY133, MEDIAPIPE33]


# --- tables --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("layout", "count"), [(COCO17, 17), (COCO_WHOLEBODY133, 133), (MEDIAPIPE33, 33)])
def test_counts(layout: KeypointLayout, count: int) -> None:
    assert layout.num_keypoints == count
    assert len(layout.names) == len(layout.sigmas) == count
    assert layout.sigma_array.shape == (count,)
    assert layout.sigma_array.dtype == np.float64


@pytest.mark.parametrize("layout", ALL, ids=lambda lay: lay.name)
def test_names_unique_and_sigmas_positive(layout: KeypointLayout) -> None:
    assert len(set(layout.names)) == len(layout.names)
    assert np.all(np.isfinite(layout.sigma_array)) and np.all(layout.sigma_array > 0)
    for a, b in layout.skeleton:
        assert 0 <= a < layout.num_keypoints and 0 <= b < layout.num_keypoints


# Literal values read off jin-s13/COCO-WholeBody evaluation/myeval_wholebody.py (body, foot, face,
# lefthand, righthand lists) and cocoapi's kpt_oks_sigmas.
@pytest.mark.parametrize(
    ("layout", "index", "name", "sigma"),
    [
        (COCO17, 0, "nose", 0.026),
        (COCO17, 3, "left_ear", 0.035),
        (COCO17, 11, "left_hip", 0.107),
        (COCO17, 16, "right_ankle", 0.089),
        (COCO_WHOLEBODY133, 17, "left_big_toe", 0.068),
        (COCO_WHOLEBODY133, 20, "right_big_toe", 0.092),
        (COCO_WHOLEBODY133, 22, "right_heel", 0.094),
        (COCO_WHOLEBODY133, 23, "face-0", 0.042),
        (COCO_WHOLEBODY133, 39, "face-16", 0.045),
        (COCO_WHOLEBODY133, 40, "face-17", 0.013),
        (COCO_WHOLEBODY133, 70, "face-47", 0.034),
        (COCO_WHOLEBODY133, 89, "face-66", 0.01),
        (COCO_WHOLEBODY133, 90, "face-67", 0.008),
        (COCO_WHOLEBODY133, 91, "left_hand_root", 0.029),
        (COCO_WHOLEBODY133, 95, "left_thumb4", 0.047),
        (COCO_WHOLEBODY133, 100, "left_middle_finger1", 0.018),
        (COCO_WHOLEBODY133, 101, "left_middle_finger2", 0.024),
        (COCO_WHOLEBODY133, 111, "left_pinky_finger4", 0.031),
        (COCO_WHOLEBODY133, 112, "right_hand_root", 0.029),
        (COCO_WHOLEBODY133, 116, "right_thumb4", 0.047),
        (COCO_WHOLEBODY133, 132, "right_pinky_finger4", 0.031),
        (MEDIAPIPE33, 0, "nose", 0.026),
        (MEDIAPIPE33, 1, "left_eye_inner", 0.025),
        (MEDIAPIPE33, 6, "right_eye_outer", 0.025),
        (MEDIAPIPE33, 9, "mouth_left", 0.025),
        (MEDIAPIPE33, 10, "mouth_right", 0.025),
        (MEDIAPIPE33, 17, "left_pinky", 0.062),
        (MEDIAPIPE33, 20, "right_index", 0.062),
        (MEDIAPIPE33, 22, "right_thumb", 0.062),
        (MEDIAPIPE33, 29, "left_heel", 0.066),
        (MEDIAPIPE33, 30, "right_heel", 0.094),
        (MEDIAPIPE33, 31, "left_foot_index", 0.068),
        (MEDIAPIPE33, 32, "right_foot_index", 0.092),
    ],
)
def test_sigma_spot_checks(layout: KeypointLayout, index: int, name: str, sigma: float) -> None:
    assert layout.names[index] == name
    assert layout.index(name) == index
    assert layout.sigmas[index] == pytest.approx(sigma, abs=1e-12)


def test_wholebody_sigma_checksums_match_source() -> None:
    # Sums of the published lists (myeval_wholebody.py), computed from the literal source numbers.
    foot = [0.068, 0.066, 0.066, 0.092, 0.094, 0.094]
    hand = [0.029, 0.022, 0.035, 0.037, 0.047, 0.026, 0.025, 0.024, 0.035, 0.018, 0.024,
            0.022, 0.026, 0.017, 0.021, 0.021, 0.032, 0.02, 0.019, 0.022, 0.031]  # fmt: skip
    s = COCO_WHOLEBODY133.sigma_array
    np.testing.assert_allclose(s[17:23], foot)
    np.testing.assert_allclose(s[91:112], hand)
    np.testing.assert_allclose(s[112:133], hand)
    assert s[23:91].sum() == pytest.approx(1.137, abs=1e-9)
    assert s.sum() == pytest.approx(3.861, abs=1e-9)
    assert COCO_WHOLEBODY133.sigmas[23:28] == (0.042, 0.043, 0.044, 0.043, 0.040)


def test_coco17_sigmas_are_official_over_ten() -> None:
    official = np.array([.26, .25, .25, .35, .35, .79, .79, .72, .72, .62, .62,
                         1.07, 1.07, .87, .87, .89, .89]) / 10.0  # fmt: skip
    np.testing.assert_allclose(COCO17.sigma_array, official, rtol=0, atol=1e-12)
    assert COCO17.names[:3] == ("nose", "left_eye", "right_eye")
    assert COCO17.names[-2:] == ("left_ankle", "right_ankle")


def test_coco17_skeleton_is_standard() -> None:
    # person_keypoints_*.json "skeleton", 1-based.
    coco_one_based = [[16, 14], [14, 12], [17, 15], [15, 13], [12, 13], [6, 12], [7, 13], [6, 7],
                      [6, 8], [7, 9], [8, 10], [9, 11], [2, 3], [1, 2], [1, 3], [2, 4], [3, 5], [4, 6],
                      [5, 7]]  # fmt: skip
    assert set(COCO17.skeleton) == {(a - 1, b - 1) for a, b in coco_one_based}


def test_wholebody_body_is_coco17() -> None:
    assert COCO_WHOLEBODY133.names[:17] == COCO17.names
    np.testing.assert_allclose(COCO_WHOLEBODY133.sigma_array[:17], COCO17.sigma_array)
    assert set(COCO17.skeleton) <= set(COCO_WHOLEBODY133.skeleton)


def test_wholebody_skeleton_feet_and_hands() -> None:
    links = set(COCO_WHOLEBODY133.skeleton)
    idx = COCO_WHOLEBODY133.index
    for side in ("left", "right"):
        ankle = idx(f"{side}_ankle")
        assert (ankle, idx(f"{side}_big_toe")) in links
        assert (ankle, idx(f"{side}_heel")) in links
        assert (idx(f"{side}_big_toe"), idx(f"{side}_small_toe")) in links
        root = idx(f"{side}_hand_root")
        for finger in ("thumb", "forefinger", "middle_finger", "ring_finger", "pinky_finger"):
            chain = [root] + [idx(f"{side}_{finger}{j}") for j in range(1, 5)]
            assert set(zip(chain[:-1], chain[1:], strict=True)) <= links


@pytest.mark.parametrize(
    ("group", "size", "first"),
    [("body", 17, 0), ("foot", 6, 17), ("face", 68, 23), ("left_hand", 21, 91), ("right_hand", 21, 112)],
)
def test_wholebody_groups(group: str, size: int, first: int) -> None:
    idx = COCO_WHOLEBODY133.group(group)
    assert idx.dtype == np.int64
    np.testing.assert_array_equal(idx, np.arange(first, first + size))


def test_wholebody_groups_partition_all_keypoints() -> None:
    all_idx = np.concatenate([COCO_WHOLEBODY133.group(g) for g in COCO_WHOLEBODY133.group_names])
    np.testing.assert_array_equal(np.sort(all_idx), np.arange(133))


@pytest.mark.parametrize("layout", [COCO17, MEDIAPIPE33], ids=lambda lay: lay.name)
def test_body_group_covers_layout(layout: KeypointLayout) -> None:
    np.testing.assert_array_equal(layout.group("body"), np.arange(layout.num_keypoints))


def test_unknown_group() -> None:
    with pytest.raises(KeyError, match="left_hand"):
        COCO_WHOLEBODY133.group("hands")


@pytest.mark.parametrize("i", range(17))
def test_mediapipe_to_coco17_maps_same_named_points(i: int) -> None:
    j = MEDIAPIPE33_TO_COCO17[i]
    assert MEDIAPIPE33.names[j] == COCO17.names[i]
    assert MEDIAPIPE33.sigmas[j] == COCO17.sigmas[i]


def test_mediapipe_to_coco17_literal() -> None:
    assert MEDIAPIPE33_TO_COCO17 == (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
    np.testing.assert_array_equal(MEDIAPIPE33.indices(COCO17.names), MEDIAPIPE33_TO_COCO17)


def test_mediapipe_matches_installed_mediapipe() -> None:
    pose_connections = pytest.importorskip("mediapipe.python.solutions.pose_connections")
    pose = pytest.importorskip("mediapipe.python.solutions.pose")
    assert MEDIAPIPE33.names == tuple(lm.name.lower() for lm in pose.PoseLandmark)
    assert set(MEDIAPIPE33.skeleton) == set(pose_connections.POSE_CONNECTIONS)
    assert len(MEDIAPIPE33.skeleton) == len(pose_connections.POSE_CONNECTIONS)


# --- lookups and validation ----------------------------------------------------------------------------


def test_index_and_indices() -> None:
    assert COCO17.index("left_wrist") == 9
    np.testing.assert_array_equal(COCO17.indices(["right_ankle", "nose"]), [16, 0])
    assert COCO17.indices([]).shape == (0,)


def test_index_unknown_lists_close_names() -> None:
    with pytest.raises(KeyError, match="left_wrist") as info:
        COCO17.index("left_wrst")
    assert "coco17" in str(info.value)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"names": ("a", "b"), "sigmas": (0.1,)}, "sigmas"),
        ({"names": ("a", "b"), "sigmas": (0.1, -0.2)}, "sigmas"),
        ({"names": ("a", "b"), "sigmas": (0.1, 0.0)}, "sigmas"),
        ({"names": ("a", "b"), "sigmas": (0.1, float("nan"))}, "sigmas"),
        ({"names": ("a", "b"), "sigmas": (0.1, float("inf"))}, "sigmas"),
        ({"names": ("a", "a"), "sigmas": (0.1, 0.1)}, "names"),
        ({"names": ("a", ""), "sigmas": (0.1, 0.1)}, "names"),
        ({"names": ("a", "b"), "sigmas": (0.1, 0.1), "skeleton": ((0, 2),)}, "skeleton"),
        ({"names": ("a", "b"), "sigmas": (0.1, 0.1), "skeleton": ((-1, 0),)}, "skeleton"),
        ({"names": ("a", "b"), "sigmas": (0.1, 0.1), "groups": (("g", (0, 5)),)}, "groups"),
        ({"names": ("a", "b"), "sigmas": (0.1, 0.1), "groups": (("g", (0,)), ("g", (1,)))}, "groups"),
    ],
)
def test_validation_errors_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        KeypointLayout(name="t", **kwargs)


def test_negative_sigma_message_has_value() -> None:
    with pytest.raises(ValueError, match=r"sigmas\[1\].*-0\.2"):
        KeypointLayout(name="t", names=("a", "b"), sigmas=(0.1, -0.2))


def test_lists_become_tuples_and_layout_is_hashable() -> None:
    lay = KeypointLayout(
        name="t", names=["a", "b"], sigmas=[0.1, 0.2], skeleton=[[0, 1]], groups={"all": [0, 1]}
    )
    assert lay.names == ("a", "b") and lay.sigmas == (0.1, 0.2)
    assert lay.skeleton == ((0, 1),)
    np.testing.assert_array_equal(lay.group("all"), [0, 1])
    assert hash(lay) == hash(KeypointLayout("t", ("a", "b"), (0.1, 0.2), ((0, 1),), (("all", (0, 1)),)))
    with pytest.raises(AttributeError):
        lay.name = "u"  # type: ignore[misc]


@pytest.mark.parametrize("name", ["coco17", "coco_wholebody133", "mediapipe33"])
def test_get_layout(name: str) -> None:
    assert get_layout(name) is LAYOUTS[name]
    assert get_layout(name).name == name


def test_get_layout_unknown_lists_valid_names() -> None:
    with pytest.raises(ValueError) as info:
        get_layout("halpe26")
    for name in LAYOUTS:
        assert name in str(info.value)


# --- OKS -----------------------------------------------------------------------------------------------

# sigma 0.05 -> vars = (2 * 0.05)**2 = 0.01; area 100; d = 1 -> e = 1 / 0.01 / 100 / 2 = 0.5.
SIG = (0.05, 0.05)
GT = np.array([[10.0, 20.0], [30.0, 40.0]])


def test_oks_identical_is_one() -> None:
    assert oks(GT, GT, [1, 1], 100.0, SIG) == pytest.approx(1.0)
    xy = np.random.default_rng(0).uniform(0, 100, (17, 2))
    assert oks(xy, xy, np.ones(17), 5000.0, COCO17) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("visible", "expected"),
    [
        ([1, 1], (1.0 + math.exp(-0.5)) / 2.0),
        ([2, 2], (1.0 + math.exp(-0.5)) / 2.0),  # COCO flag 2 counts as visible
        ([0, 1], math.exp(-0.5)),
        ([1, 0], 1.0),  # displaced point not labelled: ignored
    ],
)
def test_oks_hand_computed(visible: list[int], expected: float) -> None:
    pred = GT.copy()
    pred[1] += (0.6, 0.8)  # d = 1
    assert oks(pred, GT, visible, 100.0, SIG) == pytest.approx(expected, rel=1e-12)


def test_oks_formula_general() -> None:
    d, s, area = 3.0, 0.062, 250.0
    pred = np.array([[d, 0.0]])
    expected = math.exp(-(d**2) / (2 * area * (2 * s) ** 2))
    assert oks(pred, np.zeros((1, 2)), [1], area, [s]) == pytest.approx(expected, rel=1e-12)


def test_oks_no_visible_is_nan() -> None:
    assert math.isnan(oks(GT, GT, [0, 0], 100.0, SIG))


def test_oks_nan_prediction_counts_as_miss() -> None:
    pred = GT.copy()
    pred[1] = np.nan
    assert oks(pred, GT, [1, 1], 100.0, SIG) == pytest.approx(0.5)


def test_oks_matrix_agrees_with_oks() -> None:
    rng = np.random.default_rng(1)
    n, m, k = 4, 3, 17
    gt = rng.uniform(0, 200, (m, k, 2))
    pred = gt[rng.integers(0, m, n)] + rng.normal(0, 4, (n, k, 2))
    vis = rng.integers(0, 3, (m, k))
    vis[2] = 0  # a ground truth with nothing visible
    area = rng.uniform(500, 5000, m)
    mat = oks_matrix(pred, gt, vis, area, COCO17.sigmas)
    assert mat.shape == (n, m)
    for i in range(n):
        for j in range(m):
            want = oks(pred[i], gt[j], vis[j], area[j], COCO17.sigma_array)
            if math.isnan(want):
                assert math.isnan(mat[i, j])
            else:
                assert mat[i, j] == pytest.approx(want, rel=1e-12)
    assert np.all(np.isnan(mat[:, 2]))
    finite = mat[:, :2]
    assert np.all((finite > 0) & (finite <= 1))


@pytest.mark.parametrize(("n", "m"), [(0, 2), (2, 0), (0, 0)])
def test_oks_matrix_empty(n: int, m: int) -> None:
    out = oks_matrix(np.zeros((n, 2, 2)), np.zeros((m, 2, 2)), np.ones((m, 2)), np.ones(m), SIG)
    assert out.shape == (n, m)


@pytest.mark.parametrize(
    ("pred", "gt", "vis", "area", "sigmas", "what"),
    [
        (np.zeros((1, 2, 3)), np.zeros((1, 2, 2)), np.ones((1, 2)), [1.0], SIG, "pred_xy"),
        (np.zeros((1, 2, 2)), np.zeros((1, 3, 2)), np.ones((1, 3)), [1.0], SIG, "gt_xy"),
        (np.zeros((1, 2, 2)), np.zeros((1, 2, 2)), np.ones((1, 3)), [1.0], SIG, "gt_visible"),
        (np.zeros((1, 2, 2)), np.zeros((1, 2, 2)), np.ones((1, 2)), [1.0, 2.0], SIG, "gt_area"),
        (np.zeros((1, 2, 2)), np.zeros((1, 2, 2)), np.ones((1, 2)), [-1.0], SIG, "gt_area"),
        (np.zeros((1, 2, 2)), np.zeros((1, 2, 2)), np.ones((1, 2)), [1.0], (0.1,), "sigmas"),
        (np.zeros((1, 2, 2)), np.zeros((1, 2, 2)), np.ones((1, 2)), [1.0], (0.1, -0.1), "sigmas"),
        (np.zeros((1, 2, 2)), np.full((1, 2, 2), np.nan), np.ones((1, 2)), [1.0], SIG, "gt_xy"),
    ],
)
def test_oks_matrix_bad_input(pred, gt, vis, area, sigmas, what: str) -> None:
    with pytest.raises(ValueError, match=what):
        oks_matrix(pred, gt, vis, area, sigmas)
