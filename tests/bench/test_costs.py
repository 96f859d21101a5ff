"""Cost profiles (heedful.bench.costs): the default, validation, loading, and the jitter factor."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from heedful.bench.costs import DEFAULT_PROFILE, CostProfile, load_profile

# -- the default and validation ---------------------------------------------------------------------


def test_default_profile_values() -> None:
    d = DEFAULT_PROFILE
    assert (d.detector, d.pose, d.loop, d.jitter) == (21.0, 76.0, 1.0, 0.15)
    assert d.module_costs == {"detector": 21.0, "pose": 76.0}
    assert d.about  # says where the numbers come from
    assert d.flow == 1.0  # ms per box carried by flow (tracking/flow.py)
    assert d.to_dict() == {
        "detector": 21.0, "pose": 76.0, "loop": 1.0, "jitter": 0.15, "about": d.about, "flow": 1.0
    }  # fmt: skip
    assert CostProfile() == CostProfile(21.0, 76.0, 1.0, 0.15)  # the dataclass defaults agree


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("detector", -1.0),
        ("detector", 0.0),
        ("detector", math.nan),
        ("detector", math.inf),
        ("detector", "21"),
        ("pose", -76.0),
        ("pose", math.nan),
        ("loop", -0.5),
        ("loop", math.nan),
        ("loop", math.inf),
        ("jitter", -0.01),
        ("jitter", 2.0),
        ("jitter", math.nan),
        ("jitter", math.inf),
    ],
)
def test_a_bad_value_is_refused_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"cost profile: {field}\b.* must"):
        CostProfile(**{field: value})  # type: ignore[arg-type]


def test_edge_values_are_accepted() -> None:
    p = CostProfile(detector=None, pose=0.5, loop=0.0, jitter=0.0)
    assert p.module_costs == {"pose": 0.5}
    assert CostProfile(jitter=1.99).jitter == 1.99
    assert CostProfile(detector=None, pose=None).module_costs == {}


# -- load_profile -----------------------------------------------------------------------------------


def test_no_spec_is_the_default() -> None:
    assert load_profile(None) is DEFAULT_PROFILE


def test_trace_leaves_the_module_costs_to_the_trace() -> None:
    p = load_profile("trace")
    assert p.detector is None and p.pose is None and p.module_costs == {}
    assert (p.loop, p.jitter) == (DEFAULT_PROFILE.loop, DEFAULT_PROFILE.jitter)


def _write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "profile.json"
    path.write_text(text, encoding="utf-8")
    return str(path)


def test_a_partial_file_takes_the_rest_from_the_default(tmp_path: Path) -> None:
    p = load_profile(_write(tmp_path, json.dumps({"detector": 40.0, "jitter": 0.0})))
    assert (p.detector, p.pose, p.loop, p.jitter) == (40.0, DEFAULT_PROFILE.pose, DEFAULT_PROFILE.loop, 0.0)
    assert p.about == str(tmp_path / "profile.json")  # no "about": the file names itself
    nested = load_profile(
        _write(tmp_path, json.dumps({"costs_ms": {"pose": 30.0, "loop": 2.5}, "about": "m1"}))
    )
    assert (nested.detector, nested.pose, nested.loop, nested.jitter) == (21.0, 30.0, 2.5, 0.15)
    assert nested.about == "m1"


def test_unknown_keys_are_refused_naming_the_file(tmp_path: Path) -> None:
    spec = _write(tmp_path, json.dumps({"detector": 40.0, "tracker": 3.0}))
    with pytest.raises(ValueError, match=r"profile\.json.*unknown entries \['tracker'\]"):
        load_profile(spec)


def test_bad_json_is_refused_naming_the_file(tmp_path: Path) -> None:
    spec = _write(tmp_path, "{detector: 40")
    with pytest.raises(ValueError, match=r"profile\.json: not valid JSON"):
        load_profile(spec)
    with pytest.raises(ValueError, match=r"profile\.json: expected a JSON object"):
        load_profile(_write(tmp_path, "[21, 76]"))


def test_a_bad_value_in_a_file_is_refused_naming_the_file_and_the_field(tmp_path: Path) -> None:
    spec = _write(tmp_path, json.dumps({"pose": -3}))
    with pytest.raises(ValueError, match=r"profile\.json: cost profile: pose must"):
        load_profile(spec)


def test_a_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"nope\.json: no such file"):
        load_profile(str(tmp_path / "nope.json"))


@pytest.mark.parametrize("costs", ["5", "null"])
def test_a_costs_ms_that_is_no_object_is_refused_naming_the_file(tmp_path: Path, costs: str) -> None:
    with pytest.raises(ValueError, match=r"profile\.json"):
        load_profile(_write(tmp_path, f'{{"costs_ms": {costs}}}'))


def test_a_boolean_cost_is_refused() -> None:
    with pytest.raises(ValueError, match="detector"):
        CostProfile(detector=True)


# -- the jitter factor ------------------------------------------------------------------------------


def test_factor_is_one_without_a_seed_or_without_jitter() -> None:
    assert DEFAULT_PROFILE.factor(None, "detector", 5) == 1.0
    flat = CostProfile(jitter=0.0)
    assert all(flat.factor(seed, "pose", k) == 1.0 for seed in (0, 1, 9) for k in range(20))


def test_factor_is_deterministic_per_seed_module_and_frame() -> None:
    p = DEFAULT_PROFILE
    values = [p.factor(3, "detector", k) for k in range(50)]
    assert values == [p.factor(3, "detector", k) for k in range(50)]
    assert values == [CostProfile(jitter=0.15).factor(3, "detector", k) for k in range(50)]
    assert len(set(values)) == 50 and any(v != 1.0 for v in values)  # every frame its own draw
    assert values != [p.factor(3, "pose", k) for k in range(50)]  # each module its own draws
    assert values != [p.factor(4, "detector", k) for k in range(50)]  # each seed its own draws
    assert p.factor(0, "detector", 7) != p.factor(0, "detector", 8)


def test_seeds_draw_independently() -> None:
    n = 5000
    a = np.array([DEFAULT_PROFILE.factor(1, "detector", k) for k in range(n)])
    b = np.array([DEFAULT_PROFILE.factor(2, "detector", k) for k in range(n)])
    # the correlation of independent draws: 0 +- 1/sqrt(n) = 0.014
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.06


@pytest.mark.parametrize("jitter", [0.15, 0.5])
def test_factor_is_log_normal_of_mean_one_and_cv_jitter(jitter: float) -> None:
    n = 20000
    p = CostProfile(jitter=jitter)
    f = np.array([p.factor(11, "pose", k) for k in range(n)])
    assert np.all(f > 0)
    sigma = math.sqrt(math.log1p(jitter**2))
    # the mean's standard error is jitter / sqrt(n) (0.001 at 0.15, 0.0035 at 0.5); dropping the
    # -sigma^2/2 of the exponent would move the mean to sqrt(1 + jitter^2) (1.011, 1.118)
    assert f.mean() == pytest.approx(1.0, abs=4 * jitter / math.sqrt(n) + 1e-3)
    assert f.std(ddof=1) / f.mean() == pytest.approx(jitter, rel=0.06)
    # log-normal: the log is normal with sd sigma, and the median is exp(-sigma^2 / 2) < 1
    logs = np.log(f)
    assert logs.std(ddof=1) == pytest.approx(sigma, rel=0.03)
    assert logs.mean() == pytest.approx(-(sigma**2) / 2, abs=4 * sigma / math.sqrt(n))
    assert abs(float(np.mean(((logs - logs.mean()) / logs.std()) ** 3))) < 0.1  # symmetric log
