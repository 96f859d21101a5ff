"""The frame records' versioned schema: every line of ``frames.jsonl`` is one frame (no header
line); the first carries a ``stream`` object saying what the stream is and which schema the lines
follow. The JSON Schema ships beside this module (``frame.schema.json``, :func:`schema`);
docs/output.md describes the fields.

A change that removes or renames a field, or changes its meaning, bumps the major version; one
that only adds fields bumps the minor version.
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

SCHEMA_VERSION = (
    "1.3"  # 1.1: outputs of declared modules; 1.2: tracks' velocity, age, hits; 1.3: poses' score
)


def stream_info(
    source: str, fps: float | None, width: int, height: int, pipeline: Any, log: str
) -> dict[str, Any]:
    """The first record's ``stream`` object: ``schema_version``, the ``source`` and its nominal
    ``fps`` (None when the container gives none: times are the source's own, in seconds), the image
    ``width`` and ``height`` in pixels, the ``policy``, the ``log`` level, each module's backend and
    the layout of the records' poses (its name, keypoint names in order and skeleton; the parts'
    merge is COCO-WholeBody-133)."""
    modules = {name: stage.module.backend for name, stage in pipeline.stages.items()}
    layout = None
    lay = pipeline.pose_layout
    if lay is not None:
        layout = {
            "name": lay.name,
            "keypoint_names": list(lay.names),
            "skeleton": [list(p) for p in lay.skeleton],
        }
    return {
        "schema_version": SCHEMA_VERSION,
        "source": source,
        "fps": fps,
        "width": int(width),
        "height": int(height),
        "time_unit": "s",
        "box_format": "xyxy",
        "policy": pipeline.policy.name,
        "log": log,
        "modules": modules,
        "pose_layout": layout,
    }


@cache
def schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one ``frames.jsonl`` line."""
    text = resources.files("heedful.io").joinpath("frame.schema.json").read_text()
    return json.loads(text)
