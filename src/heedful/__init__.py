"""heedful: run a perception module only when the information it adds is worth its cost."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:
    from heedful.api import track, track_many
    from heedful.results import Boxes, KeyPoints, Result

__all__ = ["Boxes", "KeyPoints", "Result", "__version__", "track", "track_many"]


def __getattr__(name: str) -> Any:
    """``heedful.track``, ``heedful.track_many`` and the result types, imported on first use (``import heedful`` stays
    light: the CLI imports its parts as it needs them)."""
    if name in ("track", "track_many"):
        from heedful import api

        return getattr(api, name)
    if name in ("Boxes", "KeyPoints", "Result"):
        from heedful import results

        return getattr(results, name)
    raise AttributeError(f"module 'heedful' has no attribute {name!r}")
