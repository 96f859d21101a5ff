"""The baseline policies' decisions, on a synthetic scene through the real loop."""

from __future__ import annotations

import pytest

from heedful.bench.policies import IntervalPolicy, make_policy
from heedful.config import Config
from heedful.pipeline import Pipeline
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.types import Frame


def _pipeline(every: int) -> tuple[Pipeline, SyntheticScene]:
    scene = SyntheticScene(fps=30.0, actors=[Actor("person", (200, 100), (80, 200), (20.0, 0.0))])
    return Pipeline(TruthDetector(scene), TruthPose(scene), Config(), policy=IntervalPolicy(every)), scene


def _ran(pipe: Pipeline, frames: list[Frame]) -> dict[int, list[str]]:
    return {f.index: pipe.step(f).ran for f in frames}


def test_interval_runs_every_nth_frame_and_poses_on_the_same_frames() -> None:
    pipe, scene = _pipeline(3)
    ran = _ran(pipe, list(scene.frames(1.0)))
    assert [k for k, r in ran.items() if "detector" in r] == list(range(0, 30, 3))
    assert [k for k, r in ran.items() if "pose" in r] == list(range(0, 30, 3))


def test_interval_survives_dropped_frames() -> None:
    """Live, the loop drops frames: a block whose first frame is missing is served by the next one."""
    pipe, scene = _pipeline(3)
    frames = [f for f in scene.frames(1.0) if f.index not in (3, 4, 9, 12, 13, 14)]
    ran = _ran(pipe, frames)
    assert [k for k, r in ran.items() if "detector" in r] == [0, 5, 6, 10, 15, 18, 21, 24, 27]


def test_interval_validates() -> None:
    with pytest.raises(ValueError, match="interval must be >= 1"):
        IntervalPolicy(0)


def test_every_benchmarked_name_builds_its_policy() -> None:
    """Every default policy and sweep point of `heedful bench` names a policy make_policy builds
    (a misspelt sweep point would stop a benchmark after its clip's other policies ran)."""
    from heedful.bench.run import POLICIES, SWEEPS

    names = list(POLICIES) + [n for points in SWEEPS.values() for n in points]
    for name in names:
        policy = make_policy(name.partition("@")[0], (set(), set()))
        if not name.startswith("heedful"):
            assert policy.name == name.partition("@")[0]


def test_the_worth_knob_is_one_fixed_price_on_device_time() -> None:
    """``heedful@W``: W over the detector's default worth as ``Config.device_price`` (every lambda
    and the age triggers priced by it), the worths themselves untouched; the default point is
    price 1; a budget variant, whose controller sets the price, takes no knob."""
    from heedful.bench.run import config_for

    base = Config()
    default = base.worth_of("detector")
    assert default is not None
    assert config_for("heedful", base).device_price == 1.0
    assert config_for(f"heedful@{default:g}", base).device_price == pytest.approx(1.0)
    four = config_for(f"heedful@{4 * default:g}", base)
    assert four.device_price == pytest.approx(4.0) and four.worth == base.worth
    assert config_for("heedful-paper@2", base).variant == "paper"
    with pytest.raises(ValueError, match="takes no @W"):
        config_for("heedful-budget-50@1", base)
