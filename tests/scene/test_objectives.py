"""Objectives: the named profiles, user files and their errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from heedful.scene.objectives import (
    EXCLUDED,
    PROFILES,
    Objective,
    ObjectiveError,
    load_objective_file,
    objective_from_mapping,
    resolve_objective,
)
from heedful.scene.relevance import RelevanceParams, posterior


def test_profiles_exist_and_people_are_relevant() -> None:
    assert {"generic", "reading", "eating", "walking", "assembly"} <= set(PROFILES)
    for objective in PROFILES.values():
        assert objective.prior("person") == 1.0
        assert all(0 <= p <= 1 for p in objective.priors.values())
    generic = resolve_objective(None)
    assert generic.name == "generic" and generic.prior("cup") == generic.prior("anything") == 0.3


def test_profiles_rank_their_task_objects() -> None:
    eating, reading = PROFILES["eating"], PROFILES["reading"]
    assert eating.prior("cup") > eating.default > eating.prior("book") == EXCLUDED
    assert reading.prior("book") > reading.default > reading.prior("cup") == EXCLUDED
    assert PROFILES["walking"].prior("car") > PROFILES["walking"].default
    assert PROFILES["assembly"].prior("scissors") > PROFILES["assembly"].default
    assert eating.priors_for(np.array(["cup", "person", "zebra"], dtype=object)).tolist() == [0.85, 1.0, 0.1]


def test_an_excluded_class_stays_below_the_threshold_at_full_engagement() -> None:
    p = RelevanceParams()
    assert posterior(EXCLUDED, p.gain, p.limit) < p.threshold
    assert posterior(PROFILES["reading"].default, p.gain, p.limit) > 0.5  # an unlisted class can rise


def test_names_are_case_insensitive_and_unknown_names_list_the_profiles() -> None:
    assert resolve_objective("Eating") is PROFILES["eating"]
    with pytest.raises(ObjectiveError, match="generic"):
        resolve_objective("cooking")


@pytest.mark.parametrize("suffix", [".json", ".yaml", ".toml"])
def test_objective_files(tmp_path: Path, suffix: str) -> None:
    data = {"name": "kitchen", "default": 0.2, "extends": "eating", "priors": {"kettle": 0.9}, "oven": 0.7}
    path = tmp_path / f"kitchen{suffix}"
    if suffix == ".json":
        path.write_text(json.dumps(data))
    elif suffix == ".yaml":
        path.write_text("name: kitchen\ndefault: 0.2\nextends: eating\npriors: {kettle: 0.9}\noven: 0.7\n")
    else:
        path.write_text(
            'name = "kitchen"\ndefault = 0.2\nextends = "eating"\noven = 0.7\n[priors]\nkettle = 0.9\n'
        )
    objective = resolve_objective(str(path))
    assert objective.name == "kitchen" and objective.source == "file"
    assert objective.prior("kettle") == 0.9 and objective.prior("oven") == 0.7
    assert objective.prior("cup") == 0.85  # from the eating profile it extends
    assert objective.prior("zebra") == 0.2 and objective.prior("person") == 1.0


def test_flat_mapping_and_bad_values() -> None:
    flat = objective_from_mapping({"cup": 0.9, "default": 0.05, "person": 0.8})
    assert flat.prior("cup") == 0.9 and flat.prior("book") == 0.05 and flat.prior("person") == 0.8
    with pytest.raises(ObjectiveError, match="cup"):
        objective_from_mapping({"cup": 1.5})
    with pytest.raises(ObjectiveError, match="unknown profile"):
        objective_from_mapping({"extends": "cooking"})
    with pytest.raises(ObjectiveError):
        Objective("x", {"cup": True})  # type: ignore[dict-item]


def test_missing_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ObjectiveError, match="not found"):
        load_objective_file(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ObjectiveError, match="bad.json"):
        resolve_objective(str(bad))
    listed = tmp_path / "list.yaml"
    listed.write_text("- cup\n")
    with pytest.raises(ObjectiveError):
        resolve_objective(str(listed))
