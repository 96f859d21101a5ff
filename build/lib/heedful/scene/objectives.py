"""Objectives: the human's task as prior relevance per detector class (docs/relevance.md).

An :class:`Objective` maps COCO class names (the detector's) to the prior probability that an object of
that class matters to the task, with ``default`` for the classes it does not list and ``person`` for
people. Named profiles live in :data:`PROFILES`; :func:`resolve_objective` turns what a user typed
(a profile name, a YAML/TOML/JSON file, or a free-text sentence with the ``semantic`` extra) into one.

Profile values follow three levels: the task's own objects ~0.85-0.9, objects that may take part
0.3-0.6, and ``EXCLUDED`` (0.01) for classes the task rules out: the evidence boost is bounded
(``RelevanceParams.gain`` = 3 nats), so an excluded object stays below the 0.2 threshold even in a hand.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

EXCLUDED = 0.01  # prior of a class the task rules out: no evidence lifts it over the 0.2 threshold
GENERIC_OBJECT_PRIOR = 0.3  # above the threshold until evidence says otherwise, well below a person
_RESERVED = ("name", "default", "person", "priors", "extends")


class ObjectiveError(ValueError):
    """An objective could not be resolved or a file holds bad values."""


def _check_prior(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= float(value) <= 1.0:
        raise ObjectiveError(f"{what} must be a number in [0, 1], got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Objective:
    """Prior relevance per class name; ``default`` for unlisted classes, ``person`` for people."""

    name: str
    priors: Mapping[str, float] = field(default_factory=dict)
    default: float = GENERIC_OBJECT_PRIOR
    person: float = 1.0
    source: str = "profile"  # profile | file | semantic | mapping

    def __post_init__(self) -> None:
        checked = {
            str(k): _check_prior(v, f"objective {self.name!r}: prior of {k!r}")
            for k, v in self.priors.items()
        }
        object.__setattr__(self, "priors", MappingProxyType(checked))
        object.__setattr__(self, "default", _check_prior(self.default, f"objective {self.name!r}: default"))
        object.__setattr__(self, "person", _check_prior(self.person, f"objective {self.name!r}: person"))

    def __reduce__(self) -> tuple[Any, ...]:  # the read-only priors view does not pickle
        return (Objective, (self.name, dict(self.priors), self.default, self.person, self.source))

    def prior(self, class_name: str, person_class: str = "person") -> float:
        """The prior of one class (``person`` for ``person_class``, ``default`` when unlisted)."""
        name = str(class_name)
        if name in self.priors:
            return self.priors[name]
        return self.person if name == person_class else self.default

    def priors_for(self, class_names: Any, person_class: str = "person") -> np.ndarray:
        """(n,) priors of an array of class names."""
        return np.array([self.prior(c, person_class) for c in class_names], dtype=float)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "default": self.default,
            "person": self.person,
            "priors": dict(self.priors),
        }


def _profile(name: str, default: float, high: dict[str, float], excluded: tuple[str, ...] = ()) -> Objective:
    priors = {c: EXCLUDED for c in excluded} | high
    return Objective(name, priors, default=default)


_FOOD = ("banana", "apple", "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake")
_TABLEWARE = ("cup", "bottle", "wine glass", "fork", "knife", "spoon", "bowl")
_SCREENS = ("laptop", "keyboard", "mouse", "cell phone", "remote", "tv")

PROFILES: dict[str, Objective] = {
    p.name: p
    for p in (
        # no task known: every object a moderate prior that the evidence raises or lowers
        _profile("generic", GENERIC_OBJECT_PRIOR, {}),
        # eating: tableware, food and the table; reading and screen objects are ruled out
        _profile(
            "eating",
            0.1,
            {c: 0.85 for c in _TABLEWARE + _FOOD} | {"dining table": 0.6, "chair": 0.3},
            excluded=("book", "laptop", "keyboard", "mouse", "sports ball", "frisbee"),
        ),
        # reading: the book first, screens that may carry text next; tableware and food ruled out
        _profile(
            "reading",
            0.1,
            {
                "book": 0.9,
                "laptop": 0.5,
                "cell phone": 0.4,
                "tv": 0.3,
                "chair": 0.3,
                "couch": 0.3,
                "bed": 0.3,
            },
            excluded=_TABLEWARE + _FOOD + ("sports ball", "frisbee"),
        ),
        # walking: what the person can collide with or trip over, vehicles and animals first
        _profile(
            "walking",
            0.15,
            {c: 0.8 for c in ("bicycle", "car", "motorcycle", "bus", "truck", "train")}
            | {c: 0.6 for c in ("dog", "skateboard", "suitcase", "traffic light", "stop sign")}
            | {
                c: 0.4
                for c in ("chair", "bench", "fire hydrant", "potted plant", "backpack", "handbag", "umbrella")
            },
            excluded=("book", "cup", "fork", "knife", "spoon", "bowl", "keyboard", "mouse", "remote"),
        ),
        # assembly: tools and the work surface; food ruled out
        _profile(
            "assembly",
            0.2,
            {"scissors": 0.85, "knife": 0.6, "dining table": 0.5, "book": 0.4}
            | {c: 0.5 for c in _SCREENS if c != "tv"}
            | {"bottle": 0.3, "cup": 0.15},
            excluded=_FOOD,
        ),
    )
}


def objective_from_mapping(
    data: Mapping[str, Any], name: str = "custom", source: str = "mapping"
) -> Objective:
    """An objective from plain data: ``{name?, default?, person?, extends?, priors?: {class: p}}``;
    any other key is taken as a class name with its prior (a flat ``{cup: 0.9, default: 0.2}`` works)."""
    if not isinstance(data, Mapping):
        raise ObjectiveError(f"objective {name!r} must be a mapping of class names to priors, got {data!r}")
    base_name = data.get("extends")
    if base_name is not None and str(base_name) not in PROFILES:
        raise ObjectiveError(
            f"objective {name!r} extends unknown profile {base_name!r}; profiles: {sorted(PROFILES)}"
        )
    base = PROFILES[str(base_name)] if base_name is not None else PROFILES["generic"]
    priors = dict(base.priors)
    listed = data.get("priors", {})
    if not isinstance(listed, Mapping):
        raise ObjectiveError(f"objective {name!r}: priors must be a mapping of class names to priors")
    priors.update({str(k): v for k, v in listed.items()})
    priors.update({str(k): v for k, v in data.items() if k not in _RESERVED})
    return Objective(
        str(data.get("name", name)),
        priors,
        default=data.get("default", base.default),
        person=data.get("person", base.person),
        source=source,
    )


def load_objective_file(path: str | Path) -> Objective:
    """An objective from a ``.json``, ``.yaml``/``.yml`` or ``.toml`` file (see :func:`objective_from_mapping`)."""
    path = Path(path)
    if not path.is_file():
        raise ObjectiveError(f"objective file not found: {path}")
    try:
        if path.suffix == ".json":
            data = json.loads(path.read_text())
        else:
            from heedful.config import ConfigError, load_config_file

            try:
                data = load_config_file(path)
            except ConfigError as exc:
                raise ObjectiveError(str(exc).replace("config file", "objective file")) from None
    except (OSError, ValueError) as exc:
        if isinstance(exc, ObjectiveError):
            raise
        raise ObjectiveError(f"objective file {path}: {exc}") from None
    return objective_from_mapping(data, name=path.stem, source="file")


def resolve_objective(spec: str | Path | Objective | Mapping[str, Any] | None) -> Objective:
    """A profile name (``generic`` for None), a file, a mapping, or a free-text sentence.

    Free text (anything with a space that is neither a profile nor a file, e.g. "the person is making
    tea") goes to :func:`heedful.scene.semantic.semantic_objective`, which needs ``heedful[semantic]``.
    """
    if spec is None:
        return PROFILES["generic"]
    if isinstance(spec, Objective):
        return spec
    if isinstance(spec, Mapping):
        return objective_from_mapping(spec)
    text = str(spec).strip()
    if text.lower() in PROFILES:
        return PROFILES[text.lower()]
    path = Path(text)
    if path.suffix in (".json", ".yaml", ".yml", ".toml") or path.is_file():
        return load_objective_file(path)
    if " " in text:
        from heedful.scene.semantic import semantic_objective

        return semantic_objective(text)
    raise ObjectiveError(
        f"unknown objective {text!r}: give a profile ({', '.join(PROFILES)}), an objective file "
        "(.json/.yaml/.toml) or a sentence describing the task (needs heedful[semantic])"
    )
