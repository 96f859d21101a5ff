"""Typed configuration: defaults, nested building, error messages naming the field, files."""

from __future__ import annotations

from pathlib import Path

import pytest

from heedful.config import (
    BudgetSpec,
    Config,
    ConfigError,
    DetectionRewardParams,
    MotionNoise,
    PoseRewardParams,
    config_from_dict,
    load_config_file,
)
from heedful.scene.regions import SceneParams
from heedful.tracking.kalman import KalmanParams
from heedful.tracking.tracker import TrackerParams


def test_defaults_valid() -> None:
    c = Config()
    assert c.variant == "heedful" and c.pose_mode == "person"
    assert isinstance(c.scene, SceneParams) and isinstance(c.tracker, TrackerParams)
    assert isinstance(c.tracker.kalman, KalmanParams)
    assert config_from_dict({}) == c
    for cls in (MotionNoise, DetectionRewardParams, PoseRewardParams):
        cls()


def test_config_from_dict_builds_nested_params() -> None:
    c = config_from_dict(
        {
            "variant": "paper",
            "pose_mode": "frame",
            "lambdas": {"detector": 1, "pose": 0.25},
            "worth": {"detector": 2},
            "budget": {"detector": {"share": 0.5}, "pose": {"ms_per_s": 100}},
            "scene": {"zeta": 30, "analysis_width": 0},
            "tracker": {"max_misses": 5, "kalman": {"ref_dt": 0.05}},
            "motion": {"moving_scale": 3.0},
            "pose": {"person_class": "human"},
        }
    )
    assert c.variant == "paper" and c.pose_mode == "frame"
    assert c.lambdas == {"detector": 1.0, "pose": 0.25} and isinstance(c.lambdas["detector"], float)
    assert c.worth == {"detector": 2.0}
    assert c.budget == {"detector": BudgetSpec(share=0.5), "pose": BudgetSpec(ms_per_s=100.0)}
    assert c.scene.zeta == 30.0 and isinstance(c.scene.zeta, float) and c.scene.analysis_width == 0
    assert c.scene.epsilon == SceneParams().epsilon  # untouched fields keep their defaults
    assert c.tracker.max_misses == 5 and c.tracker.kalman.ref_dt == 0.05
    assert c.tracker.kalman.std_weight_position == KalmanParams().std_weight_position
    assert c.motion.moving_scale == 3.0 and c.pose.person_class == "human"


@pytest.mark.parametrize(
    ("data", "names"),
    [
        ({"scne": {}}, ["scne", "scene", "tracker", "variant"]),
        ({"scene": {"zeta": 1, "zetta": 2}}, ["scene.zetta", "zeta", "epsilon"]),
        ({"tracker": {"kalman": {"ref": 1}}}, ["tracker.kalman.ref", "ref_dt"]),
    ],
)
def test_unknown_key_named_with_valid_fields(data: dict, names: list[str]) -> None:
    with pytest.raises(ConfigError) as exc:
        config_from_dict(data)
    msg = str(exc.value)
    assert "unknown field" in msg and "valid fields" in msg
    for name in names:
        assert name in msg


@pytest.mark.parametrize(
    ("data", "path"),
    [
        ({"scene": {"zeta": "high"}}, "scene.zeta"),
        ({"scene": {"zeta": True}}, "scene.zeta"),  # a bool is not a number
        ({"scene": {"hist_bins": 3.5}}, "scene.hist_bins"),
        ({"tracker": {"max_misses": "3"}}, "tracker.max_misses"),
        ({"tracker": {"kalman": {"ref_dt": [1]}}}, "tracker.kalman.ref_dt"),
        ({"lambdas": {"pose": "x"}}, "lambdas.pose"),
        ({"lambdas": [1, 2]}, "lambdas"),
        ({"variant": 3}, "variant"),
        ({"pose": {"person_class": 1}}, "pose.person_class"),
        ({"scene": 5}, "scene"),
        ({"budget": {"pose": 3}}, "budget.pose"),
    ],
)
def test_wrong_type_names_the_path(data: dict, path: str) -> None:
    with pytest.raises(ConfigError, match=path.replace(".", r"\.")):
        config_from_dict(data)


@pytest.mark.parametrize(
    ("data", "field", "value"),
    [
        ({"lambdas": {"detector": -1}}, "lambdas.detector", "-1"),
        ({"worth": {"pose": 0}}, "worth.pose", "0"),
        ({"scene": {"epsilon": 1.5}}, "epsilon", "1.5"),
        ({"scene": {"bg_change_ratio": -0.1}}, "bg_change_ratio", "-0.1"),
        ({"scene": {"zeta": 300}}, "zeta", "300"),
        ({"tracker": {"match_iou": 2}}, "match_iou", "2"),
        ({"tracker": {"new_track_score": -0.5}}, "new_track_score", "-0.5"),
        ({"tracker": {"max_misses": 0}}, "max_misses", "0"),
        ({"tracker": {"kalman": {"ref_dt": -1}}}, "ref_dt", "-1"),
        ({"motion": {"still_scale": 0}}, "still_scale", "0"),
        ({"detection": {"new_object_relevance": 1.5}}, "new_object_relevance", "1.5"),
        ({"detection": {"discovery_rate_hz": -1}}, "discovery_rate_hz", "-1"),
        ({"pose": {"confidence_eps": 0.7}}, "confidence_eps", "0.7"),
        ({"pose": {"prior_confidence": 1.0}}, "prior_confidence", "1.0"),
        ({"pose": {"drift_moving": -0.1}}, "drift_moving", "-0.1"),
        ({"budget": {"pose": {"share": 1.5}}}, "share", "1.5"),
        ({"budget": {"pose": {"ms_per_s": 0}}}, "ms_per_s", "0"),
        ({"variant": "fast"}, "variant", "fast"),
        ({"pose_mode": "crowd"}, "pose_mode", "crowd"),
    ],
)
def test_out_of_range_names_field_and_value(data: dict, field: str, value: str) -> None:
    with pytest.raises(ConfigError) as exc:
        config_from_dict(data)
    msg = str(exc.value)
    assert field in msg and value in msg


@pytest.mark.parametrize("spec", [{}, {"ms_per_s": 10, "share": 0.5}])
def test_budget_spec_needs_exactly_one(spec: dict) -> None:
    with pytest.raises(ConfigError, match="exactly one"):
        config_from_dict({"budget": {"detector": spec}})


def test_budget_spend_is_all_or_up_to_from_a_file_and_named_when_wrong() -> None:
    from heedful.config import config_from_data

    cfg = config_from_data({"budget": {"device": {"share": 0.5, "spend": "up-to"}}})
    assert cfg.budget["device"].spend == "up-to"
    with pytest.raises(ConfigError, match="BudgetSpec.spend must be one of all, up-to, got 'most'"):
        config_from_data({"budget": {"device": {"share": 0.5, "spend": "most"}}})


def test_config_error_is_a_value_error() -> None:
    assert issubclass(ConfigError, ValueError)
    with pytest.raises(ValueError):
        Config(variant="nope")
    with pytest.raises(ConfigError, match="Config.budget.x"):
        Config(budget={"x": 0.5})  # type: ignore[dict-item]


YAML = """
variant: paper
lambdas:
  detector: 0.5
scene:
  zeta: 20
  analysis_width: 0
tracker:
  max_misses: 4
  kalman:
    ref_dt: 0.04
budget:
  pose:
    share: 0.25
"""

TOML = """
variant = "paper"

[lambdas]
detector = 0.5

[scene]
zeta = 20
analysis_width = 0

[tracker]
max_misses = 4

[tracker.kalman]
ref_dt = 0.04

[budget.pose]
share = 0.25
"""


@pytest.mark.parametrize(("name", "text"), [("c.yaml", YAML), ("c.yml", YAML), ("c.toml", TOML)])
def test_yaml_and_toml_files_load(tmp_path: Path, name: str, text: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    c = config_from_dict(load_config_file(path))
    assert c.variant == "paper" and c.lambdas == {"detector": 0.5}
    assert c.scene.zeta == 20.0 and c.scene.analysis_width == 0
    assert c.tracker.max_misses == 4 and c.tracker.kalman.ref_dt == 0.04
    assert c.budget["pose"] == BudgetSpec(share=0.25)


def test_empty_yaml_is_defaults(tmp_path: Path) -> None:
    path = tmp_path / "empty.yaml"
    path.write_text("")
    assert config_from_dict(load_config_file(path)) == Config()


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        ("c.json", "{}", "must end in"),
        ("c.yaml", "- 1\n- 2\n", "table of fields"),
        ("missing.yaml", None, "not found"),
    ],
)
def test_bad_files(tmp_path: Path, name: str, text: str | None, match: str) -> None:
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config_file(path)


def test_worth_based_default_lambda() -> None:
    c = Config(worth={"detector": 4.0, "pose": 3.0}, pose=PoseRewardParams(value="information"))
    assert c.lam("detector", 20.0) == pytest.approx(0.2)  # 4 nats per 20 ms
    assert c.lam("pose", 30.0, keypoints=17) == pytest.approx(3.0 * 17 / 30.0)  # worth per keypoint
    assert c.lam("detector", 0.0) == pytest.approx(4.0 / 1e-6)  # zero cost guarded
    # a declared stage with no worth of its own: the detector's worth per ms (4 nats per 20 ms)
    assert c.lam("other", 8.0, detector_ms=20.0) == pytest.approx(4.0 / 20.0)
    with pytest.raises(ValueError, match="priced per ms as the detector"):
        c.lam("other", 8.0)
    configured = c.replace(lambdas={"detector": 0.01})
    assert configured.lam("detector", 20.0) == 0.01 and configured.lam("pose", 30.0, 17) == c.lam(
        "pose", 30.0, 17
    )
    # unset: the default worth of the detector's unit (object-frames of box-AP credit in heedful,
    # nats in the paper variant and with detection.value = "information")
    assert Config().worth == {} and Config().lam("detector", 10.0) == pytest.approx(0.5 / 10.0)
    assert Config(variant="paper").lam("detector", 10.0) == pytest.approx(4.0 / 10.0)
    info = Config(detection=DetectionRewardParams(value="information"))
    assert info.detector_value == "information" and info.worth_of("detector") == 4.0
    assert Config(variant="paper").detector_value == "information"
    # pose valued in accuracy (heedful's default) has no worth of its own: the detector's price
    # per ms; in nats (the paper variant, pose.value = "information") 2 nats per keypoint
    assert Config().pose_value == "accuracy" and Config().worth_of("pose") is None
    assert Config().lam("pose", 76.0, 133, detector_ms=20.0) == pytest.approx(Config().lam("detector", 20.0))
    with pytest.raises(ValueError, match="detector_ms"):
        Config().lam("pose", 76.0)
    # a keypoint stage (the whole body or a part) buys its credit at keypoint_price of the
    # detector's price per ms (all of it by default), in heedful's variant only
    det = Config().lam("detector", 20.0)
    third = Config(keypoint_price=1.0 / 3.0)
    assert third.lam("pose", 76.0, 133, 20.0, keypoint_stage=True) == pytest.approx(det / 3.0)
    assert Config().lam("hands", 9.0, 42, 20.0, keypoint_stage=True) == pytest.approx(det)
    assert Config(variant="paper", worth={"pose": 2.0}).lam(
        "pose", 80.0, 1, 20.0, keypoint_stage=True
    ) == pytest.approx(2.0 / 80.0)
    for bad in (0.0, -1.0, float("nan"), "third"):
        with pytest.raises(ConfigError, match="keypoint_price"):
            Config(keypoint_price=bad)  # type: ignore[arg-type]
    assert Config(worth={"pose": 2.0}).lam("pose", 80.0, 133, detector_ms=20.0) == pytest.approx(2.0 / 80.0)
    assert (
        Config(variant="paper").pose_value == "information"
        and Config(variant="paper").worth_of("pose") == 2.0
    )
    with pytest.raises(ConfigError, match="PoseRewardParams.value"):
        PoseRewardParams(value="nats")
    with pytest.raises(ConfigError, match="credit_share"):
        Config(credit_share="objects")
