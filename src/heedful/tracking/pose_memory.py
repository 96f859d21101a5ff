"""Poses carried with their track's box between pose runs (estimation while skipped).

For each track the last pose is stored relative to the box it was estimated in. While the pose
module is skipped, the pose follows the track's current box (translation and scale) and its
confidences are extrapolated from the last two runs (paper Eq. "s_hat"); such poses are flagged
``estimated``. The memory also keeps what the pose rewards need: the times of the last two runs,
the per-keypoint sigma of the last run and the box's positional variance at that time.

Each track's run is a :class:`PoseMemo` (:meth:`PoseMemory.get`); the same numbers are also packed
into a :class:`MemoTable`, one row (a *slot*) per track, so that the per-frame readers (the pose
rewards, the carried poses) gather every person's fields with one array index per field instead
of listing and stacking memos person by person.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from heedful.rewards.pose import confidence_slope, extrapolate_confidence, extrapolate_with_slope


@dataclass
class PoseMemo:
    rel_xy: np.ndarray  # (k, 2) keypoints in box-normalised coordinates of the run's box
    conf_last: np.ndarray  # (k,)
    conf_prev: np.ndarray | None
    t_last: float
    t_prev: float | None
    sigma_last: np.ndarray  # (k,) pixel std of each keypoint at the last run
    box_var_at_run: float  # mean positional variance (px^2) of the track's box at the last run
    produced: np.ndarray  # (k,) bool: keypoints the backend produced at the last run
    box_wh: np.ndarray  # (2,) width, height (px) of the box the last run was on
    runs: int = 1  # pose runs on this track so far
    found: int = 1  # of which produced at least one keypoint

    # A memo is replaced, never changed, on each run: what is derived from it is computed once.
    @cached_property
    def slope(self) -> np.ndarray:
        """(k,) confidence change per second between the last two runs (:func:`confidence_slope`)."""
        return confidence_slope(self.conf_last, self.conf_prev, self.t_last, self.t_prev)

    @cached_property
    def empty(self) -> bool:
        """The last run found nobody in the crop."""
        return not bool(self.produced.any())

    @cached_property
    def confidence_sum(self) -> float:
        """Summed confidence of the last run: the keypoints it located (prices its next run)."""
        return float(self.conf_last.sum())

    @property
    def success_rate(self) -> float:
        """Laplace estimate of the chance that the next run finds the person: (found + 1) / (runs + 2)."""
        return (self.found + 1.0) / (self.runs + 2.0)


class MemoTable:
    """The memos' per-frame fields as arrays, one row per slot (rows of freed slots are stale and
    never read). Index every field with :meth:`PoseMemory.slots`."""

    def __init__(self, capacity: int, k: int) -> None:
        self.k = k
        self.rel_xy = np.zeros((capacity, k, 2))
        self.conf_last = np.zeros((capacity, k))
        self.slope = np.zeros((capacity, k))
        self.produced = np.zeros((capacity, k), dtype=bool)
        self.sigma_last = np.ones((capacity, k))
        self.t_last = np.zeros(capacity)
        self.box_var_at_run = np.zeros(capacity)
        self.box_wh = np.ones((capacity, 2))
        self.confidence_sum = np.zeros(capacity)
        self.success_rate = np.ones(capacity)
        self.empty = np.ones(capacity, dtype=bool)

    _FIELDS = (
        "rel_xy", "conf_last", "slope", "produced", "sigma_last", "t_last", "box_var_at_run", "box_wh",
        "confidence_sum", "success_rate", "empty",
    )  # fmt: skip

    def __len__(self) -> int:
        return len(self.t_last)

    def grown(self) -> MemoTable:
        """A table of twice the capacity holding this one's rows."""
        bigger = MemoTable(2 * len(self), self.k)
        for name in self._FIELDS:
            getattr(bigger, name)[: len(self)] = getattr(self, name)
        return bigger

    def write(self, slot: int, memo: PoseMemo) -> None:
        self.rel_xy[slot] = memo.rel_xy
        self.conf_last[slot] = memo.conf_last
        self.slope[slot] = memo.slope
        self.produced[slot] = memo.produced
        self.sigma_last[slot] = memo.sigma_last
        self.t_last[slot] = memo.t_last
        self.box_var_at_run[slot] = memo.box_var_at_run
        self.box_wh[slot] = memo.box_wh
        self.confidence_sum[slot] = memo.confidence_sum
        self.success_rate[slot] = memo.success_rate
        self.empty[slot] = memo.empty


class PoseMemory:
    """Per-track pose memos; bounded by the live tracks (call :meth:`prune`)."""

    def __init__(self) -> None:
        self._memos: dict[int, PoseMemo] = {}
        self._slot: dict[int, int] = {}
        self._free: list[int] = []
        self.table: MemoTable | None = None  # created by the first run (its keypoint count)
        self._version = 0  # counts records: the cached confidences below are of one version
        self._conf_key: tuple[float, float, float | None, int] | None = None
        self._conf_all = np.zeros((0, 0))

    def __contains__(self, track_id: int) -> bool:
        return track_id in self._memos

    def __len__(self) -> int:
        return len(self._memos)

    def get(self, track_id: int) -> PoseMemo | None:
        return self._memos.get(track_id)

    def slots(self, track_ids: list[int]) -> np.ndarray:
        """(n,) table row of each track's memo, -1 where the track has none."""
        get = self._slot.get
        return np.array([get(tid, -1) for tid in track_ids], dtype=np.int64)

    def record(
        self, track_id: int, xy: np.ndarray, conf: np.ndarray, box: np.ndarray, t: float, sigma: np.ndarray,
        box_var: float,
    ) -> None:  # fmt: skip
        x1, y1, x2, y2 = np.asarray(box, float)
        size = np.array([max(x2 - x1, 1e-6), max(y2 - y1, 1e-6)])
        rel = (np.asarray(xy, float) - [x1, y1]) / size
        old = self._memos.get(track_id)
        conf = np.asarray(conf, float)
        memo = PoseMemo(
            rel_xy=rel,
            conf_last=conf.copy(),
            conf_prev=None if old is None else old.conf_last,
            t_last=float(t),
            t_prev=None if old is None else old.t_last,
            sigma_last=np.asarray(sigma, float).copy(),
            box_var_at_run=float(box_var),
            produced=conf > 0,
            box_wh=size,
            runs=1 if old is None else old.runs + 1,
            found=int(np.any(conf > 0)) + (0 if old is None else old.found),
        )
        self._memos[track_id] = memo
        self._table_for(len(conf))
        slot = self._slot_of(track_id)  # may grow the table: write to the table after
        assert self.table is not None
        self.table.write(slot, memo)
        self._version += 1

    def _table_for(self, k: int) -> MemoTable:
        if self.table is None:
            self.table = MemoTable(8, k)
            self._free = list(range(7, -1, -1))
        elif self.table.k != k:
            raise ValueError(
                f"pose run with {k} keypoints recorded into a memory of {self.table.k}-keypoint poses: "
                "one pipeline carries one keypoint layout"
            )
        return self.table

    def _slot_of(self, track_id: int) -> int:
        slot = self._slot.get(track_id)
        if slot is not None:
            return slot
        assert self.table is not None
        if not self._free:
            used = len(self.table)
            self.table = self.table.grown()
            self._free = list(range(len(self.table) - 1, used - 1, -1))
        slot = self._slot[track_id] = self._free.pop()
        return slot

    def estimate(
        self, track_id: int, box: np.ndarray, t: float, eps: float, horizon_s: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints carried with ``box`` (xyxy) and confidences extrapolated to time ``t``."""
        memo = self._memos[track_id]
        x1, y1, x2, y2 = np.asarray(box, float)
        xy = memo.rel_xy * [x2 - x1, y2 - y1] + [x1, y1]
        conf = extrapolate_confidence(
            memo.conf_last, memo.conf_prev, memo.t_last, memo.t_prev, t, eps, horizon_s
        )
        return xy, np.where(memo.produced, conf, 0.0)

    def confidence_at(
        self, slots: np.ndarray, t: float, eps: float, horizon_s: float | None = None
    ) -> np.ndarray:
        """(m, k) confidences of the memos at table rows ``slots`` extrapolated to time ``t``: the
        numbers of :func:`extrapolate_confidence` memo by memo (no previous run: slope 0). Every
        row is extrapolated in one batch, once per time and set of runs (the rewards and the
        carried poses of a frame ask for the same numbers)."""
        table = self.table
        if table is None:
            raise KeyError("no pose has been recorded")
        key = (float(t), float(eps), horizon_s, self._version)
        if key != self._conf_key:
            self._conf_key = key
            self._conf_all = extrapolate_with_slope(
                table.conf_last, table.slope, t - table.t_last, eps, horizon_s
            )
        return self._conf_all[slots]

    def extrapolated_confidence(
        self, track_ids: list[int], t: float, eps: float, horizon_s: float | None = None
    ) -> np.ndarray:
        """:meth:`confidence_at` by track id."""
        return self.confidence_at(self._known_slots(track_ids), t, eps, horizon_s)

    def carry(
        self, slots: np.ndarray, boxes: np.ndarray, t: float, eps: float, horizon_s: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`estimate` for the memos at table rows ``slots`` with their (m, 4) ``boxes``:
        (m, k, 2) keypoints and (m, k) confidences."""
        conf = self.confidence_at(slots, t, eps, horizon_s)  # checks the table exists
        table = self.table
        assert table is not None
        boxes = np.asarray(boxes, float).reshape(-1, 4)
        xy = table.rel_xy[slots] * (boxes[:, 2:] - boxes[:, :2])[:, None, :] + boxes[:, None, :2]
        return xy, np.where(table.produced[slots], conf, 0.0)

    def estimate_many(
        self, track_ids: list[int], boxes: np.ndarray, t: float, eps: float, horizon_s: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`carry` by track id."""
        return self.carry(self._known_slots(track_ids), boxes, t, eps, horizon_s)

    def _known_slots(self, track_ids: list[int]) -> np.ndarray:
        missing = [tid for tid in track_ids if tid not in self._slot]
        if missing:
            raise KeyError(f"no pose memo for track(s) {missing}")
        return self.slots(track_ids)

    def prune(self, live_ids: np.ndarray) -> None:
        if len(self._memos) <= len(live_ids) and not self._memos.keys() - set(live_ids.tolist()):
            return
        live = set(int(i) for i in live_ids)
        for tid in [k for k in self._memos if k not in live]:
            del self._memos[tid]
            self._free.append(self._slot.pop(tid))
