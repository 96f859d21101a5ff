"""Relevance hook (paper III-A.2): each track's probability r in [0, 1] of mattering to the task.

A relevance model sees the previous frame's state (tracks and poses) and returns one r per
track. The default, :class:`UniformRelevance`, returns 1.0 for every track, which makes every
reward the paper's unweighted one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class SceneState:
    """The previous frame's state as a relevance model sees it."""

    t: float
    track_ids: np.ndarray  # (n,)
    xyxy: np.ndarray  # (n, 4)
    class_name: np.ndarray  # (n,)
    moving: np.ndarray  # (n,) bool
    poses: dict[int, tuple[np.ndarray, np.ndarray]]  # track id -> (xy (k, 2), confidence (k,))
    layout_name: str | None


class RelevanceModel(Protocol):
    def relevance(self, state: SceneState) -> np.ndarray:
        """(n,) relevance of each track of ``state`` in [0, 1]."""
        ...


class UniformRelevance:
    """r = 1 for every track."""

    def relevance(self, state: SceneState) -> np.ndarray:
        return np.ones(len(state.track_ids))
