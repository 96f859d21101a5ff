"""Modules users add without touching heedful: stages registered under the ``heedful.modules``
entry-point group (docs/extending.md).

A distribution declares, in its ``pyproject.toml``::

    [project.entry-points."heedful.modules"]
    tags = "my_tags:make_stage"

where ``make_stage()`` returns a :class:`~heedful.stages.base.Stage` named ``tags``. ``heedful run
--modules detector,pose,tags`` then schedules it beside the built-in stages, ``heedful modules``
lists it, and ``heedful.track(..., modules=...)`` takes the same list (examples/aruco is one).
"""

from __future__ import annotations

import re
from importlib.metadata import EntryPoint, entry_points

from heedful.stages.base import RUNS_ON, Stage

GROUP = "heedful.modules"
# the tracker's boxes, the whole-body pose on people, and the whole body as three parts (parts.py)
BUILTIN = ("detector", "pose", "body", "hands", "face")
DEFAULT_MODULES = "detector,pose"
_NAME = re.compile(r"[a-z][a-z0-9_]*")


def installed() -> dict[str, EntryPoint]:
    """The stages installed under the entry-point group, by name (read from the installed
    distributions' metadata at each call: nothing is imported)."""
    return {ep.name: ep for ep in entry_points(group=GROUP) if ep.name not in BUILTIN}


def known_modules() -> list[str]:
    """Every module name a run, a config or a cost may name: the built-in ones, then those
    installed under the entry points (sorted)."""
    return [*BUILTIN, *sorted(installed())]


def parse_modules(spec: str) -> list[str]:
    """``"detector,pose,aruco"`` -> the names, checked: known (built in or installed), each once,
    the detector among them (its tracks are what the other stages run on and are scored by)."""
    names = [part.strip() for part in spec.split(",") if part.strip()]
    if not names:
        raise ValueError(f"--modules: no module named in {spec!r}; e.g. {DEFAULT_MODULES}")
    known = known_modules()
    for name in names:
        if name not in known:
            raise ValueError(
                f"--modules: unknown module {name!r}; installed: {', '.join(known)} (a module of your own is "
                f"registered under the {GROUP!r} entry-point group: docs/extending.md)"
            )
    duplicated = sorted({n for n in names if names.count(n) > 1})
    if duplicated:
        raise ValueError(f"--modules: {duplicated[0]!r} named twice")
    if "detector" not in names:
        raise ValueError("--modules: the detector is needed (its tracks are what the other modules run on)")
    if "pose" in names and {"body", "hands", "face"} & set(names):
        raise ValueError(
            "--modules: pose is the whole body already; name it, or its parts (body,hands,face), not both"
        )
    return names


def resolve_modules(modules: str | None, pose: str) -> tuple[str, list[str]]:
    """``--modules`` (None: the default, the detector and pose) with ``--pose`` -> the pose
    backend to build ("none" when pose is not among the modules) and the module names, checked."""
    names = parse_modules(modules or DEFAULT_MODULES)
    if modules is not None and "pose" in names and pose == "none":
        raise ValueError("--modules names pose but --pose is none: drop one of them")
    return (pose if "pose" in names else "none"), names


def load(name: str) -> Stage:
    """The stage registered as ``name``: its entry point loaded and called, the result checked."""
    ep = installed().get(name)
    if ep is None:
        raise ValueError(f"no module {name!r} is registered under the {GROUP!r} entry-point group")
    try:
        factory = ep.load()
    except Exception as exc:
        raise ValueError(
            f"module {name!r} ({ep.value}) could not be imported: {type(exc).__name__}: {exc}"
        ) from exc
    stage = factory()
    if not isinstance(stage, Stage):
        raise ValueError(
            f"module {name!r}: {ep.value} returned a {type(stage).__name__}, not a heedful Stage"
        )
    if stage.name != name:
        raise ValueError(f"module {name!r}: {ep.value} returned a stage named {stage.name!r}")
    if not _NAME.fullmatch(name) or stage.runs_on not in RUNS_ON:
        raise ValueError(f"module {name!r}: names are lower-case words, runs_on one of {RUNS_ON}")
    for attr in ("cost_ms", "cost", "backend", "kind"):
        if not hasattr(stage.module, attr):
            raise ValueError(
                f"module {name!r}: its model has no {attr!r} (subclass heedful.modules.base.DetectorModule "
                "or PoseModule: docs/extending.md)"
            )
    return stage


def load_all(names: list[str]) -> list[Stage]:
    """The stages of ``names`` beyond the detector and the whole-body pose: the parts
    (stages/parts.py) and those installed under the entry points, loaded."""
    from heedful.stages.parts import build_part_stages

    return [*build_part_stages(names), *(load(name) for name in names if name not in BUILTIN)]
