"""Poses carried with their track's box between pose runs (estimation while skipped).

For each track the last pose is stored relative to the box it was estimated in. While the pose
module is skipped, the pose follows the track's current box (translation and scale) and its
confidences are extrapolated from the last two runs (paper Eq. "s_hat"); such poses are flagged
``estimated``. The memory also keeps what the pose rewards need: the times of the last two runs,
the per-keypoint sigma of the last run and the box's positional variance at that time.

The memory is a :class:`MemoTable`, one row (a *slot*) per track: a pose run's results are
written for all its people at once, and the per-frame readers (the pose rewards, the carried
poses) gather every person's fields with one array index per field (:meth:`PoseMemory.slots`).
:meth:`PoseMemory.get` returns one track's row as a :class:`PoseMemo`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from heedful.rewards.pose import confidence_slope, extrapolate_confidence, extrapolate_with_slope


@dataclass(frozen=True)
class PoseMemo:
    """One track's last pose run, as the memory holds it (a copy of its table row)."""

    rel_xy: np.ndarray  # (k, 2) keypoints in box-normalised coordinates of the run's box
    conf_last: np.ndarray  # (k,)
    conf_prev: np.ndarray | None  # (k,) of the run before, None after the first
    t_last: float
    t_prev: float | None
    sigma_last: np.ndarray  # (k,) pixel std of each keypoint at the last run
    box_var_at_run: float  # mean positional variance (px^2) of the track's box at the last run
    produced: np.ndarray  # (k,) bool: keypoints the backend produced at the last run
    box_wh: np.ndarray  # (2,) width, height (px) of the box the last run was on
    runs: int  # pose runs on this track so far
    found: int  # of which produced at least one keypoint
    slope: np.ndarray  # (k,) confidence change per second between the last two runs
    empty: bool  # the last run found nobody in the crop
    confidence_sum: float  # summed confidence of the last run: the keypoints it located
    success_rate: float  # Laplace estimate (found + 1) / (runs + 2) that the next run finds the person


class MemoTable:
    """The memos as arrays, one row per slot (rows of freed slots are stale and never read)."""

    def __init__(self, capacity: int, k: int) -> None:
        self.k = k
        self.rel_xy = np.zeros((capacity, k, 2))
        self.conf_last = np.zeros((capacity, k))
        self.conf_prev = np.zeros((capacity, k))
        self.t_last = np.zeros(capacity)
        self.t_prev = np.full(capacity, np.nan)  # NaN: no previous run
        self.slope = np.zeros((capacity, k))
        self.produced = np.zeros((capacity, k), dtype=bool)
        self.sigma_last = np.ones((capacity, k))
        self.box_var_at_run = np.zeros(capacity)
        # positional variance (px^2) of the box the keypoints are anchored to (reanchor): the
        # run's box, then the box of the last correction
        self.anchor_var = np.zeros(capacity)
        self.box_wh = np.ones((capacity, 2))
        self.runs = np.zeros(capacity, dtype=np.int64)
        self.found = np.zeros(capacity, dtype=np.int64)
        self.confidence_sum = np.zeros(capacity)
        self.success_rate = np.ones(capacity)
        self.empty = np.ones(capacity, dtype=bool)

    _FIELDS = (
        "rel_xy", "conf_last", "conf_prev", "t_last", "t_prev", "slope", "produced", "sigma_last",
        "box_var_at_run", "anchor_var", "box_wh", "runs", "found", "confidence_sum", "success_rate", "empty",
    )  # fmt: skip

    def __len__(self) -> int:
        return len(self.t_last)

    def grown(self) -> MemoTable:
        """A table of twice the capacity holding this one's rows."""
        bigger = MemoTable(2 * len(self), self.k)
        for name in self._FIELDS:
            getattr(bigger, name)[: len(self)] = getattr(self, name)
        return bigger

    def memo(self, slot: int) -> PoseMemo:
        has_prev = bool(np.isfinite(self.t_prev[slot]))
        return PoseMemo(
            rel_xy=self.rel_xy[slot].copy(),
            conf_last=self.conf_last[slot].copy(),
            conf_prev=self.conf_prev[slot].copy() if has_prev else None,
            t_last=float(self.t_last[slot]),
            t_prev=float(self.t_prev[slot]) if has_prev else None,
            sigma_last=self.sigma_last[slot].copy(),
            box_var_at_run=float(self.box_var_at_run[slot]),
            produced=self.produced[slot].copy(),
            box_wh=self.box_wh[slot].copy(),
            runs=int(self.runs[slot]),
            found=int(self.found[slot]),
            slope=self.slope[slot].copy(),
            empty=bool(self.empty[slot]),
            confidence_sum=float(self.confidence_sum[slot]),
            success_rate=float(self.success_rate[slot]),
        )


class PoseMemory:
    """Per-track pose memos; bounded by the live tracks (call :meth:`prune`)."""

    def __init__(self) -> None:
        self._slot: dict[int, int] = {}
        self._free: list[int] = []
        self.table: MemoTable | None = None  # created by the first run (its keypoint count)
        self._version = 0  # counts runs recorded: the cached confidences below are of one version
        self._conf_key: tuple[float, float, float | None, int] | None = None
        self._conf_all = np.zeros((0, 0))

    def __contains__(self, track_id: int) -> bool:
        return track_id in self._slot

    def __len__(self) -> int:
        return len(self._slot)

    def get(self, track_id: int) -> PoseMemo | None:
        slot = self._slot.get(track_id)
        return None if slot is None or self.table is None else self.table.memo(slot)

    def last_run_time(self, track_id: int) -> float | None:
        """Time of the track's last pose run (None: never posed)."""
        slot = self._slot.get(track_id)
        return None if slot is None or self.table is None else float(self.table.t_last[slot])

    def slots(self, track_ids: list[int]) -> np.ndarray:
        """(n,) table row of each track's memo, -1 where the track has none."""
        get = self._slot.get
        return np.array([get(tid, -1) for tid in track_ids], dtype=np.int64)

    def record(
        self, track_id: int, xy: np.ndarray, conf: np.ndarray, box: np.ndarray, t: float, sigma: np.ndarray,
        box_var: float,
    ) -> None:  # fmt: skip
        """One person's pose run at time ``t`` on ``box`` (xyxy): (k, 2) keypoints, (k,)
        confidences and sigmas, the box's positional variance then."""
        self.record_many(
            [track_id], np.asarray(xy, float)[None], np.asarray(conf, float)[None], np.asarray(box, float)[None],
            t, np.asarray(sigma, float)[None], np.array([box_var], float),
        )  # fmt: skip

    def record_many(
        self, track_ids: list[int], xy: np.ndarray, conf: np.ndarray, boxes: np.ndarray, t: float,
        sigma: np.ndarray, box_var: np.ndarray,
    ) -> None:  # fmt: skip
        """A pose run at time ``t`` on the (distinct) ``track_ids``: (m, k, 2) keypoints, (m, k)
        confidences and sigmas, (m, 4) xyxy boxes and (m,) positional variances."""
        if not track_ids:
            return
        conf = np.asarray(conf, dtype=np.float64)
        if len(set(track_ids)) != len(track_ids):
            raise ValueError(f"one pose run recorded twice for a track: {track_ids}")
        self._table_for(conf.shape[1])
        known = self._slot
        had = np.array([tid in known for tid in track_ids], dtype=bool)
        slots = np.array(
            [known[tid] if tid in known else self._slot_of(tid) for tid in track_ids], dtype=np.int64
        )
        table = self.table  # after the slots: _slot_of may have grown it
        assert table is not None
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        size = np.maximum(boxes[:, 2:] - boxes[:, :2], 1e-6)
        t_prev = np.where(had, table.t_last[slots], np.nan)
        conf_prev = table.conf_last[slots]
        table.conf_prev[slots] = conf_prev
        table.t_prev[slots] = t_prev
        table.slope[slots] = confidence_slope(conf, conf_prev, float(t), t_prev)
        table.rel_xy[slots] = (np.asarray(xy, dtype=np.float64) - boxes[:, None, :2]) / size[:, None, :]
        table.conf_last[slots] = conf
        table.t_last[slots] = t
        produced = conf > 0
        table.produced[slots] = produced
        table.sigma_last[slots] = sigma
        table.box_var_at_run[slots] = box_var
        table.anchor_var[slots] = box_var
        table.box_wh[slots] = size
        found_now = produced.any(axis=1)
        runs = np.where(had, table.runs[slots] + 1, 1)
        found = np.where(had, table.found[slots], 0) + found_now
        table.runs[slots] = runs
        table.found[slots] = found
        table.success_rate[slots] = (found + 1.0) / (runs + 2.0)
        table.empty[slots] = ~found_now
        table.confidence_sum[slots] = conf.sum(axis=1)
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
        """Keypoints carried with ``box`` (xyxy) and confidences extrapolated to time ``t``, from
        the memo by the paper's formula (:func:`extrapolate_confidence`); :meth:`carry` batches it."""
        memo = self.get(track_id)
        if memo is None:
            raise KeyError(f"no pose memo for track {track_id}")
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

    def reanchor(
        self, track_ids: list[int], old: np.ndarray, old_var: np.ndarray, new: np.ndarray, new_var: np.ndarray
    ) -> None:
        """A detection moved these tracks' boxes from ``old`` to ``new`` ((n, 4) xyxy, with their
        (n,) positional variances): re-anchor each one's keypoints so that they keep the share
        ``a / v_old`` of their place (``a``: the anchor's variance, the box's when the pose was
        measured or last re-anchored) and follow the box for the rest.

        The keypoints were measured where the person was; the box they are carried with had an
        error ``e`` then, and gained the motion error ``m`` since (variances ``a`` and
        ``v_old - a``). A correction by ``e + m`` is the box's error, not the person's motion: the
        carried keypoints err by ``m`` (the carry) before it and by ``s m - (1 - s) e`` after keeping
        a share ``s`` of their place; least squares gives ``s = a / v_old``. Following the box
        wholly (s = 0, the carry before) moved every pose by its box's error on the run's frame;
        keeping them wholly (s = 1) left a walker's pose behind when the flow had lagged it."""
        table = self.table
        if table is None or not track_ids:
            return
        slots = self.slots(track_ids)
        keep = slots >= 0
        if not keep.any():
            return
        s = slots[keep]
        old = np.asarray(old, float).reshape(-1, 4)[keep]
        new = np.asarray(new, float).reshape(-1, 4)[keep]
        size_old = np.maximum(old[:, 2:] - old[:, :2], 1e-6)[:, None, :]
        size_new = np.maximum(new[:, 2:] - new[:, :2], 1e-6)[:, None, :]
        v_old = np.asarray(old_var, float)[keep]
        share = np.clip(np.divide(table.anchor_var[s], v_old, out=np.ones(len(s)), where=v_old > 0), 0.0, 1.0)
        xy = table.rel_xy[s] * size_old + old[:, None, :2]  # where the keypoints are carried now
        kept = (xy - new[:, None, :2]) / size_new
        table.rel_xy[s] = share[:, None, None] * kept + (1.0 - share[:, None, None]) * table.rel_xy[s]
        table.anchor_var[s] = np.asarray(new_var, float)[keep]

    def prune(self, live_ids: np.ndarray) -> None:
        if len(self._slot) <= len(live_ids) and not self._slot.keys() - set(live_ids.tolist()):
            return
        live = set(int(i) for i in live_ids)
        for tid in [k for k in self._slot if k not in live]:
            self._free.append(self._slot.pop(tid))
