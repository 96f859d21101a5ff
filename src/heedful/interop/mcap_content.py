"""What each channel of an MCAP recording carries for a frame (:mod:`heedful.interop.mcap_out`):
the JSON payloads and their JSON schemas (only the types Foxglove's JSON-schema reader takes: no
nullable types, no nested arrays), and the boxes and keypoints as ``foxglove.ImageAnnotations``
(measured boxes in the track's colour and thick, estimated ones muted, thin and labelled ``est``
with their age; keypoints above confidence 0.3 and the skeleton, carried poses muted).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["box_label", "decision_summary", "foxglove_annotations", "json_schemas", "payloads"]

IMAGE_TOPIC = "/camera/image/compressed"
ANNOTATIONS_TOPIC = "/heedful/annotations"  # Foxglove mode
DETECTIONS_TOPIC = "/heedful/detections"  # ROS 2 mode
TRACKS_TOPIC = "/heedful/tracks"
POSES_TOPIC = "/heedful/poses"
DECISIONS_TOPIC = "/heedful/decisions"
LATENCY_TOPIC = "/heedful/latency"
JSON_TOPICS = (TRACKS_TOPIC, POSES_TOPIC, DECISIONS_TOPIC, LATENCY_TOPIC)


# --- the JSON channels ---------------------------------------------------------------------------


def _why(decision: dict[str, Any]) -> str:
    """A decision's reason as ``--log compact`` words it (the record may be at either level)."""
    if "why" in decision:
        return str(decision["why"])
    if decision.get("g1_reason"):
        return str(decision["g1_reason"])
    lam = decision.get("lambda")
    if isinstance(lam, int | float) and lam > 0:
        return "worth its cost" if decision.get("run") else "not worth its cost"
    return ""


def decision_summary(decision: dict[str, Any]) -> dict[str, Any]:
    """A module's decision as recordings and the ROS 2 node give it: run, why, and what the record
    has of g1, gain, cost_ms, lambda, reward, terms and targets, with price = lambda * cost_ms."""
    out: dict[str, Any] = {"run": bool(decision.get("run")), "why": _why(decision)}
    out.update(
        {k: decision[k] for k in ("g1", "gain", "cost_ms", "lambda", "reward") if decision.get(k) is not None}
    )
    if isinstance(out.get("lambda"), int | float) and isinstance(out.get("cost_ms"), int | float):
        out["price"] = float(out["lambda"]) * float(out["cost_ms"])
    for key in ("terms", "targets"):
        if decision.get(key):
            out[key] = decision[key]
    return out


def _keypoints(pose: dict[str, Any]) -> dict[str, Any]:
    """A pose with its keypoints as three arrays (Foxglove's JSON reader takes no nested arrays);
    a keypoint without finite coordinates is written at (0, 0) with confidence 0."""
    given = pose.get("keypoints")
    kp = np.asarray(given if given is not None else [], dtype=np.float64)
    kp = kp.reshape(len(kp), -1) if kp.size else np.zeros((0, 3))
    conf = kp[:, 2] if kp.shape[1] > 2 else np.ones(len(kp))
    bad = ~(np.all(np.isfinite(kp[:, :2]), axis=1) & np.isfinite(conf))
    xy, conf = np.where(bad[:, None], 0.0, kp[:, :2]), np.where(bad, 0.0, conf)
    out = {
        k: pose[k] for k in ("track_id", "layout", "measured", "age_ms", "score") if pose.get(k) is not None
    }
    return {**out, "x": xy[:, 0].tolist(), "y": xy[:, 1].tolist(), "confidence": conf.tolist()}


def payloads(record: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The JSON channels' messages for one frame record (docs/output.md): topic -> payload."""
    base = {"frame": int(record.get("index", 0)), "t": float(record["t"])}
    tracks = [{k: v for k, v in track.items() if v is not None} for track in record.get("tracks", [])]
    modules = {name: decision_summary(d) for name, d in (record.get("decisions") or {}).items()}
    latency = {
        k: record.get(k) for k in ("latency_ms", "age_ms", "dropped_before", "scheduler_ms", "module_ms")
    }
    return {
        TRACKS_TOPIC: {**base, "tracks": tracks},
        POSES_TOPIC: {**base, "poses": [_keypoints(p) for p in record.get("poses", [])]},
        DECISIONS_TOPIC: {
            **base,
            "ran": list(record.get("ran", [])),
            "arrived": list(record.get("arrived", [])),
            "modules": modules,
        },
        LATENCY_TOPIC: {**base, **{k: v for k, v in latency.items() if v is not None}},
    }


_NUMBER, _INTEGER = {"type": "number"}, {"type": "integer"}
_BOOLEAN, _STRING = {"type": "boolean"}, {"type": "string"}
_NUMBERS = {"type": "array", "items": _NUMBER}


def _object(properties: dict[str, Any], required: tuple[str, ...] = ()) -> dict[str, Any]:
    """An object schema; ``properties`` always present (Foxglove's reader iterates it)."""
    return {"type": "object", "properties": properties, **({"required": list(required)} if required else {})}


def json_schemas(record: dict[str, Any]) -> dict[str, tuple[str, dict[str, Any]]]:
    """Topic -> (schema name, JSON schema) of :func:`payloads`, naming the first record's modules and
    their gain terms so that Foxglove offers them as message paths (the Plot panel's, say)."""
    decisions = record.get("decisions") or {}
    names = dict.fromkeys([*((record.get("stream") or {}).get("modules") or {}), *decisions])

    def decision(name: str) -> dict[str, Any]:
        terms = _object({k: _NUMBER for k in (decisions.get(name) or {}).get("terms") or {}})
        fields = dict.fromkeys(("gain", "cost_ms", "lambda", "price", "reward"), _NUMBER)
        return _object(
            {
                "run": _BOOLEAN,
                "why": _STRING,
                "g1": _BOOLEAN,
                **fields,
                "terms": terms,
                "targets": _object({}),
            },
            ("run", "why"),
        )

    track = _object(
        {
            **{"id": _INTEGER, "xyxy": _NUMBERS, "class": _STRING, "class_id": _INTEGER, "score": _NUMBER},
            **{"relevance": _NUMBER, "relevant": _BOOLEAN, "measured": _BOOLEAN, "age_ms": _NUMBER},
            **{"velocity": _NUMBERS, "track_age_s": _NUMBER, "hits": _INTEGER, "entropy": _NUMBER},
            "measured_xyxy": _NUMBERS,
        },
        ("id", "xyxy", "measured"),
    )
    pose = _object(
        {"track_id": _INTEGER, "layout": _STRING, "measured": _BOOLEAN, "age_ms": _NUMBER, "score": _NUMBER}
        | {"x": _NUMBERS, "y": _NUMBERS, "confidence": _NUMBERS},
        ("x", "y", "confidence"),
    )
    per_module = _object({name: _NUMBER for name in names})
    bodies = {
        TRACKS_TOPIC: ("heedful.Tracks", {"tracks": {"type": "array", "items": track}}),
        POSES_TOPIC: ("heedful.Poses", {"poses": {"type": "array", "items": pose}}),
        DECISIONS_TOPIC: (
            "heedful.Decisions",
            {
                "ran": {"type": "array", "items": _STRING},
                "arrived": {"type": "array", "items": _STRING},
                "modules": _object({name: decision(name) for name in names}),
            },
        ),
        LATENCY_TOPIC: (
            "heedful.Latency",
            {"latency_ms": _NUMBER, "age_ms": per_module, "dropped_before": _INTEGER}
            | {"scheduler_ms": _NUMBER, "module_ms": per_module},
        ),
    }
    return {
        topic: (
            name,
            {
                "$schema": "https://json-schema.org/draft/2020-12/schema",
                "title": name,
                **_object({"frame": _INTEGER, "t": _NUMBER, **body}, ("frame", "t")),
            },
        )
        for topic, (name, body) in bodies.items()
    }


# --- Foxglove's image annotations ----------------------------------------------------------------

_BOX_THICKNESS = {True: 3.0, False: 1.5}  # measured, estimated
_LIMB_THICKNESS = {True: 2.0, False: 1.0}
_POINT_SIZE = {True: 5.0, False: 3.0}


def box_label(track: dict[str, Any]) -> str:
    """``#id class score``, and ``est`` with the age for a box the filter estimated."""
    score = track.get("score")
    parts = [
        f"#{track.get('id', '?')}",
        str(track.get("class", "")),
        f"{score:.2f}" if score is not None else "",
    ]
    if not track.get("measured", True):
        age = track.get("age_ms")
        parts += ["est", f"{age:.0f}ms" if age is not None else ""]
    return " ".join(p for p in parts if p)


def _colour(ident: Any, measured: bool) -> Any:
    """The track's colour (as in the annotated video); muted and a little transparent if estimated."""
    from foxglove.messages import Color

    from heedful.io.annotate import track_colour

    rgb: tuple[float, ...] = track_colour(ident if isinstance(ident, int) else -1)
    if not measured:
        rgb = tuple(0.45 * c + 0.55 * 128 for c in rgb)
    return Color(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=1.0 if measured else 0.8)


def _skeleton(name: Any, stream: dict[str, Any] | None) -> list[tuple[int, int]]:
    layout = (stream or {}).get("pose_layout") or {}
    if layout.get("name") == name and layout.get("skeleton") is not None:
        return [(int(a), int(b)) for a, b in layout["skeleton"]]
    from heedful.layouts import get_layout

    try:
        return [(int(a), int(b)) for a, b in get_layout(str(name)).skeleton]
    except ValueError:  # a layout heedful does not know: its points alone
        return []


def foxglove_annotations(record: dict[str, Any], stamp: Any, stream: dict[str, Any] | None = None) -> Any:
    """The frame's boxes, labels, keypoints and skeletons as a ``foxglove.ImageAnnotations``."""
    from foxglove.messages import (
        Color,
        ImageAnnotations,
        Point2,
        PointsAnnotation,
        PointsAnnotationType,
        TextAnnotation,
    )

    from heedful.types import KEYPOINT_MIN_CONF

    points, texts = [], []
    for track in record.get("tracks", []):
        x1, y1, x2, y2 = (float(v) for v in track["xyxy"])
        measured = bool(track.get("measured", True))
        colour = _colour(track.get("id"), measured)
        corners = [Point2(x=x1, y=y1), Point2(x=x2, y=y1), Point2(x=x2, y=y2), Point2(x=x1, y=y2)]
        points.append(
            PointsAnnotation(
                timestamp=stamp,
                type=PointsAnnotationType.LineLoop,
                points=corners,
                outline_color=colour,
                thickness=_BOX_THICKNESS[measured],
            )
        )
        ink = Color(r=0.0, g=0.0, b=0.0, a=1.0) if measured else Color(r=1.0, g=1.0, b=1.0, a=1.0)
        texts.append(
            TextAnnotation(
                timestamp=stamp,
                position=Point2(x=x1, y=max(y1 - 4.0, 12.0)),
                text=box_label(track),
                font_size=13.0 if measured else 11.0,
                text_color=ink,
                background_color=colour,
            )
        )
    for pose in record.get("poses", []):
        flat = _keypoints(pose)
        x, y, conf = (np.asarray(flat[k]) for k in ("x", "y", "confidence"))
        ok = conf > KEYPOINT_MIN_CONF
        measured = bool(pose.get("measured", True))
        colour = _colour(pose.get("track_id"), measured)
        limbs = [
            Point2(x=float(x[i]), y=float(y[i]))
            for a, b in _skeleton(pose.get("layout"), stream)
            if a < len(ok) and b < len(ok) and ok[a] and ok[b]
            for i in (a, b)
        ]
        if limbs:
            points.append(
                PointsAnnotation(
                    timestamp=stamp,
                    type=PointsAnnotationType.LineList,
                    points=limbs,
                    outline_color=colour,
                    thickness=_LIMB_THICKNESS[measured],
                )
            )
        if ok.any():
            points.append(
                PointsAnnotation(
                    timestamp=stamp,
                    type=PointsAnnotationType.Points,
                    points=[Point2(x=float(x[i]), y=float(y[i])) for i in np.flatnonzero(ok)],
                    outline_color=colour,
                    fill_color=colour,
                    thickness=_POINT_SIZE[measured],
                )
            )
    return ImageAnnotations(timestamp=stamp, points=points, texts=texts)
