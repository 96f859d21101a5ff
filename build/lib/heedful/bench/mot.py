"""Human box-and-identity labels in MOTChallenge format, and tracking metrics by TrackEval.

* :func:`load_mot_sequence` reads a MOTChallenge sequence folder (``seqinfo.ini`` and
  ``gt/gt.txt``) into a :class:`MotSequence`: one :class:`MotFrame` (ids and ``xyxy`` pixel boxes)
  per video frame, video frame ``i`` (0-based) being MOT frame ``i + 1``, and the boxes of the rows
  TrackEval ignores (``conf`` 0) apart in :attr:`MotSequence.ignored`.
* :func:`tracking_metrics` scores a tracker's frames against the labels with TrackEval's own
  metric classes (``HOTA``, ``CLEAR`` for MOTA/MOTP, ``Identity`` for IDF1), fed through their
  ``eval_sequence(data)`` with the data dict TrackEval's ``MotChallenge2DBox`` dataset builds for
  the MOT15 benchmark. Nothing of the metrics is re-implemented here.
* :func:`write_mot_txt` / :func:`read_mot_txt` write and read MOTChallenge results text (what
  TrackEval's MOTChallenge dataset reads as a tracker file).

Boxes are ``xyxy`` float pixels inside heedful; MOTChallenge files hold ``left, top, width, height``
and are converted at this boundary (``right = left + width``, ``bottom = top + height``, the same
sums TrackEval's ``_calculate_box_ious(..., box_format='xywh')`` does, so the IoUs are identical).

What TrackEval 1.3.0 does with ``conf`` 0 ground-truth rows for MOT15 (read in
``trackeval/datasets/mot_challenge_2d_box.py``):

* ``_load_raw_file`` keeps every gt row and records ``zero_marked = conf.astype(int)`` (the
  ``conf`` column truncated toward zero, so a fractional ``conf`` such as 0.5 also counts as 0;
  :func:`load_mot_sequence` uses the same truncation). The IoUs of *all* gt rows, zero-marked
  included, against the tracker boxes are computed first (``get_raw_seq_data``).
* ``get_preprocessed_seq_data`` removes tracker boxes only in its step 2 (Hungarian match at IoU
  0.5 to gt rows of a *distractor class*), and that step is skipped when ``BENCHMARK == 'MOT15'``
  (MOT15 has no classes). So no tracker box is removed: a tracker box on a ``conf`` 0 person is
  not forgiven, it is a false positive unless it matches a ``conf`` != 0 person.
* Step 4 then drops the zero-marked gt rows (and their rows of the similarity matrix); they are
  neither matched nor counted as misses. Ids are relabelled to ``0..n-1`` over what is left.

So under MOT15 the ``conf`` 0 rows play no part in the metrics at all; :func:`tracking_metrics`
takes them (``ignored``) anyway and builds the data exactly as that code does (similarities over
all rows, then the zero-marked rows dropped), so that passing ``seq.ignored`` is always right.
(For MOT16/17/20 TrackEval also removes tracker boxes matched to distractor classes, which MOT15
labels do not carry.)
"""

from __future__ import annotations

import configparser
import contextlib
import io
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MotError",
    "MotFrame",
    "MotSequence",
    "check_length",
    "load_mot_sequence",
    "parse_gt_option",
    "read_mot_txt",
    "tracking_metrics",
    "write_mot_txt",
]

_TRACKEVAL_MISSING = (
    "trackeval is not installed: run `bash scripts/setup.sh` (it installs trackeval==1.3.0 with --no-deps)"
)
_COLUMNS = "frame, id, left, top, width, height, conf, x, y, z"
_THRESHOLD = 0.5  # CLEAR's and Identity's IoU threshold (TrackEval's default, the MOTChallenge one)


class MotError(ValueError):
    """A MOTChallenge sequence folder or file that cannot be used as it is."""


def _as_ids(ids: Any) -> np.ndarray:
    arr = np.asarray(ids)
    if arr.ndim != 1:
        arr = arr.reshape(-1)
    if arr.size and arr.dtype.kind == "f" and not np.all(np.isfinite(arr) & (arr == np.round(arr))):
        raise ValueError(f"track ids must be whole numbers, got {arr.tolist()}")
    if arr.size and arr.dtype.kind not in "iuf":
        raise ValueError(f"track ids must be integers, got dtype {arr.dtype}")
    out = arr.astype(np.int64)
    out.setflags(write=False)
    return out


def _as_boxes(xyxy: Any, what: str = "xyxy") -> np.ndarray:
    arr = np.asarray(xyxy, dtype=float)
    if arr.size == 0:
        arr = arr.reshape(0, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{what} must have shape (n, 4), got {arr.shape}")
    out = arr.copy()
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class MotFrame:
    """The boxes of one frame: ``ids`` (n,) int, ``xyxy`` (n, 4) float pixels (read-only copies)."""

    ids: np.ndarray
    xyxy: np.ndarray

    def __post_init__(self) -> None:
        ids = _as_ids(self.ids)
        xyxy = _as_boxes(self.xyxy)
        if len(ids) != len(xyxy):
            raise ValueError(f"MotFrame has {len(ids)} ids but {len(xyxy)} boxes")
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "xyxy", xyxy)

    @classmethod
    def empty(cls) -> MotFrame:
        return cls(np.empty(0, dtype=np.int64), np.empty((0, 4)))

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True, eq=False)
class MotSequence:
    """A MOTChallenge ground-truth sequence.

    ``frames[i]`` holds video frame ``i`` (MOT frame ``i + 1``): the rows to be matched (``conf``
    truncated to an int is not 0). ``ignored[i]`` holds the (m, 4) ``xyxy`` boxes of that frame's
    ``conf`` 0 rows (see the module docstring for what TrackEval does with them).
    """

    name: str
    folder: Path
    frame_rate: float | None
    length: int
    width: int | None
    height: int | None
    frames: tuple[MotFrame, ...]
    ignored: tuple[np.ndarray, ...]

    def person_boxes(self) -> tuple[np.ndarray, ...]:
        """Per video frame, the (n, 4) ``xyxy`` boxes of the people to be matched."""
        return tuple(f.xyxy for f in self.frames)

    @property
    def num_boxes(self) -> int:
        """Number of boxes to be matched (``conf`` != 0 rows)."""
        return sum(len(f) for f in self.frames)

    @property
    def num_ignored(self) -> int:
        """Number of ``conf`` 0 rows."""
        return sum(len(b) for b in self.ignored)


# --------------------------------------------------------------------------------------------- reading


def _split_row(line: str) -> list[str]:
    fields = [f.strip() for f in (line.split(",") if "," in line else line.split())]
    if fields and fields[-1] == "":  # a trailing comma, as TrackEval tolerates
        fields = fields[:-1]
    return fields


def _parse_rows(
    path: Path, length: int, *, min_cols: int, positive_size: bool, what: str
) -> list[tuple[int, int, int, float, float, float, float, float]]:
    """``(line_no, frame, id, left, top, width, height, conf)`` per non-blank line, validated."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise MotError(f"cannot read {what} {path}: {e}") from e
    rows = []
    seen: dict[tuple[int, int], int] = {}
    names = _COLUMNS.split(", ")
    for line_no, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        fields = _split_row(line)
        where = f"{path}, line {line_no}"
        if len(fields) < min_cols:
            raise MotError(
                f"{where}: {len(fields)} columns, need at least {min_cols} ({', '.join(names[:min_cols])}); "
                f"fix the line or remove it: {line.strip()!r}"
            )
        values = []
        for col, field in enumerate(fields[:7]):
            try:
                v = float(field)
            except ValueError:
                raise MotError(
                    f"{where}: column {col + 1} ({names[col]}) is {field!r}, not a number; "
                    f"MOTChallenge rows are comma-separated numbers ({_COLUMNS})"
                ) from None
            if not math.isfinite(v):
                raise MotError(f"{where}: column {col + 1} ({names[col]}) is {field!r}; it must be finite")
            values.append(v)
        frame_f, id_f, left, top, width, height = values[:6]
        conf = values[6] if len(values) > 6 else 1.0
        for col, v in ((0, frame_f), (1, id_f)):
            if v != round(v):
                raise MotError(f"{where}: {names[col]} {v} is not a whole number; fix the line")
        frame, tid = int(frame_f), int(id_f)
        if positive_size and (width <= 0 or height <= 0):
            raise MotError(
                f"{where}: width {width} and height {height} must both be > 0 (a box of no area "
                "cannot be matched); fix or remove the line"
            )
        if not positive_size and (width < 0 or height < 0):
            raise MotError(f"{where}: width {width} and height {height} must be >= 0; fix the line")
        if not 1 <= frame <= length:
            raise MotError(
                f"{where}: frame {frame} is outside 1..{length} (MOT frames are 1-based and the "
                f"sequence has {length} frames); fix the line or the sequence length"
            )
        key = (frame, tid)
        if key in seen:
            raise MotError(
                f"{where}: id {tid} appears twice in frame {frame} (first on line {seen[key]}); "
                "an id may hold one box per frame: remove or renumber one of them"
            )
        seen[key] = line_no
        rows.append((line_no, frame, tid, left, top, width, height, conf))
    return rows


def _ini_number(section: configparser.SectionProxy, key: str, ini: Path, kind: type) -> Any:
    raw = section.get(key)
    if raw is None or raw.strip() == "":
        return None
    try:
        return kind(raw.strip())
    except ValueError:
        raise MotError(
            f"{ini}: [Sequence] {key}={raw!r} is not {'an integer' if kind is int else 'a number'}; "
            "fix the value or remove the line"
        ) from None


def load_mot_sequence(folder: str | Path) -> MotSequence:
    """Read a MOTChallenge sequence folder: ``seqinfo.ini`` and ``gt/gt.txt``.

    ``seqinfo.ini`` must have a ``[Sequence]`` section with an integer ``seqLength``; ``name``
    (default: the folder's name), ``frameRate``, ``imWidth`` and ``imHeight`` are optional.
    ``gt/gt.txt`` rows are ``frame, id, left, top, width, height, conf[, x, y, z]`` (at least 7
    columns; blank lines are skipped; TrackEval's own file loader also wants the 8th, the class,
    which MOT15 files carry and heedful does not need). Raises :class:`MotError` naming the file, the line and the
    fix for anything TrackEval would refuse or that cannot be a label (see the checks below).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise MotError(
            f"MOT sequence folder {folder} does not exist or is not a folder; pass the folder "
            "that holds seqinfo.ini and gt/gt.txt (e.g. .../mot15/PETS09-S2L1)"
        )
    ini = folder / "seqinfo.ini"
    if not ini.is_file():
        raise MotError(
            f"{ini} is missing: a MOTChallenge sequence folder needs seqinfo.ini with a [Sequence] "
            "section giving seqLength (the number of frames)"
        )
    parser = configparser.ConfigParser()
    try:
        parser.read(ini)
    except configparser.Error as e:
        raise MotError(f"{ini} cannot be parsed as an ini file ({e}); fix its syntax") from e
    if not parser.has_section("Sequence"):
        raise MotError(f"{ini} has no [Sequence] section; add one with seqLength=<number of frames>")
    sec = parser["Sequence"]
    length = _ini_number(sec, "seqLength", ini, int)
    if length is None:
        raise MotError(f"{ini}: [Sequence] has no seqLength; add seqLength=<number of frames>")
    if length < 1:
        raise MotError(f"{ini}: seqLength={length} must be a positive number of frames")
    frame_rate = _ini_number(sec, "frameRate", ini, float)
    width = _ini_number(sec, "imWidth", ini, int)
    height = _ini_number(sec, "imHeight", ini, int)
    name = (sec.get("name") or "").strip() or folder.name

    gt_path = folder / "gt" / "gt.txt"
    if not gt_path.is_file():
        raise MotError(
            f"{gt_path} is missing: the labels go in gt/gt.txt inside the sequence folder, "
            f"one row per box: {_COLUMNS}"
        )
    rows = _parse_rows(gt_path, length, min_cols=7, positive_size=True, what="ground truth")

    ids: list[list[int]] = [[] for _ in range(length)]
    boxes: list[list[list[float]]] = [[] for _ in range(length)]
    ign: list[list[list[float]]] = [[] for _ in range(length)]
    for _, frame, tid, left, top, w, h, conf in rows:
        box = [left, top, left + w, top + h]
        if int(conf) == 0:  # TrackEval: zero_marked = conf.astype(int); kept where != 0
            ign[frame - 1].append(box)
        else:
            ids[frame - 1].append(tid)
            boxes[frame - 1].append(box)
    return MotSequence(
        name=name,
        folder=folder,
        frame_rate=frame_rate,
        length=length,
        width=width,
        height=height,
        frames=tuple(MotFrame(np.asarray(i, dtype=np.int64), np.asarray(b)) for i, b in zip(ids, boxes)),
        ignored=tuple(_as_boxes(b) for b in ign),
    )


def check_length(seq: MotSequence, frames: int) -> None:
    """:class:`MotError` unless the video's ``frames`` equals the labels' ``seqLength``."""
    if int(frames) != seq.length:
        raise MotError(
            f"the video has {int(frames)} frames but {seq.folder / 'seqinfo.ini'} gives seqLength="
            f"{seq.length} for {seq.name}: the labels are for another cut of the video; use the "
            "video the labels were made for (MOT frame i + 1 = video frame i)"
        )


def parse_gt_option(text: str) -> tuple[str, Path]:
    """``"STEM=MOTDIR"`` -> ``(stem, Path(MOTDIR))``; ValueError explaining the form otherwise."""
    form = (
        "expected STEM=MOTDIR: the video's file name without extension, '=', and the MOT "
        "sequence folder holding seqinfo.ini and gt/gt.txt (e.g. pets09-walking=../shared/data/gt/mot15/PETS09-S2L1)"
    )
    stem, sep, folder = text.partition("=")
    stem, folder = stem.strip(), folder.strip()
    if not sep or not stem or not folder:
        raise ValueError(f"{form}; got {text!r}")
    if "/" in stem or "\\" in stem:
        raise ValueError(f"{form}; got {text!r}, whose STEM {stem!r} is a path, not a file stem")
    return stem, Path(folder)


def read_mot_txt(path: str | Path, length: int) -> tuple[MotFrame, ...]:
    """Read MOTChallenge results text (as :func:`write_mot_txt` writes) into ``length`` frames.

    Every row counts (its ``conf`` is a score, not an ignore flag); MOT frame ``f`` goes to video
    frame ``f - 1``. :class:`MotError` for a missing file, a bad row, a frame outside
    ``1..length`` or an id twice in one frame.
    """
    path = Path(path)
    if not path.is_file():
        raise MotError(f"MOT results file {path} does not exist")
    rows = _parse_rows(path, int(length), min_cols=6, positive_size=False, what="MOT results")
    ids: list[list[int]] = [[] for _ in range(int(length))]
    boxes: list[list[list[float]]] = [[] for _ in range(int(length))]
    for _, frame, tid, left, top, w, h, _conf in rows:
        ids[frame - 1].append(tid)
        boxes[frame - 1].append([left, top, left + w, top + h])
    return tuple(MotFrame(np.asarray(i, dtype=np.int64), np.asarray(b)) for i, b in zip(ids, boxes))


# --------------------------------------------------------------------------------------------- writing


def write_mot_txt(
    path: str | Path, frames: Sequence[MotFrame], scores: Sequence[np.ndarray] | None = None
) -> None:
    """Write MOTChallenge results text: ``frame, id, left, top, width, height, conf, -1, -1, -1``.

    ``frame`` is 1-based (video frame ``i`` -> ``i + 1``), ``conf`` the box's score (1 without
    ``scores``); coordinates and scores are rounded to 2 decimals. Ids must be >= 0 (TrackEval
    relabels ids through an array indexed by id). Written atomically: a temporary file in the same
    folder, then ``os.replace``.
    """
    path = Path(path)
    if scores is not None and len(scores) != len(frames):
        raise ValueError(f"scores has {len(scores)} entries but frames has {len(frames)}")
    lines = []
    for t, fr in enumerate(frames):
        n = len(fr.ids)
        conf = np.ones(n) if scores is None else np.asarray(scores[t], dtype=float).reshape(-1)
        if len(conf) != n:
            raise ValueError(f"frame {t}: {len(conf)} scores for {n} boxes")
        if n and np.any(fr.ids < 0):
            raise ValueError(f"frame {t}: negative track ids {fr.ids[fr.ids < 0].tolist()}; MOT ids are >= 0")
        if n and not (np.all(np.isfinite(fr.xyxy)) and np.all(np.isfinite(conf))):
            raise ValueError(f"frame {t}: boxes and scores must be finite")
        wh = fr.xyxy[:, 2:] - fr.xyxy[:, :2]
        if n and np.any(wh < 0):
            raise ValueError(
                f"frame {t}: boxes must have x2 >= x1 and y2 >= y1 (xyxy), got {fr.xyxy.tolist()}"
            )
        for tid, (x1, y1), (w, h), c in zip(
            fr.ids.tolist(), fr.xyxy[:, :2].tolist(), wh.tolist(), conf.tolist()
        ):
            lines.append(f"{t + 1},{tid},{x1:.2f},{y1:.2f},{w:.2f},{h:.2f},{c:.2f},-1,-1,-1\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.writelines(lines)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


# --------------------------------------------------------------------------------------------- metrics


def _relabel(ids_per_t: list[np.ndarray]) -> tuple[list[np.ndarray], int]:
    """Ids mapped to 0..n-1 in sorted order of the original ids (as TrackEval's id map does)."""
    nonempty = [i for i in ids_per_t if len(i)]
    if not nonempty:
        return [np.empty(0, dtype=int) for _ in ids_per_t], 0
    unique = np.unique(np.concatenate(nonempty))
    return [np.searchsorted(unique, i).astype(int) for i in ids_per_t], len(unique)


def _mot15_data(
    gt: Sequence[MotFrame], tracker: Sequence[MotFrame], ignored: Sequence[np.ndarray] | None, box_ious: Any
) -> dict[str, Any]:
    """The dict ``MotChallenge2DBox.get_preprocessed_seq_data`` returns for BENCHMARK='MOT15'."""
    gt_ids, tr_ids, gt_dets, tr_dets, sims = [], [], [], [], []
    num_gt_dets = num_tracker_dets = 0
    for t, (g, k) in enumerate(zip(gt, tracker)):
        for what, ids in (("ground truth", g.ids), ("tracker", k.ids)):
            if len(np.unique(ids)) != len(ids):
                raise ValueError(f"{what} frame {t} has the same id more than once: {ids.tolist()}")
        ign = _as_boxes(ignored[t], f"ignored[{t}]") if ignored is not None else np.empty((0, 4))
        # raw data: every gt row, the zero-marked ones last; IoU of all of them (get_raw_seq_data)
        raw_gt = np.concatenate([g.xyxy, ign])
        zero_marked = np.concatenate([np.ones(len(g), dtype=int), np.zeros(len(ign), dtype=int)])
        sim = box_ious(raw_gt.copy(), k.xyxy.copy(), box_format="x0y0x1y1")
        # MOT15: no tracker box removed (step 2 skipped); gt rows kept where zero_marked != 0
        keep = np.not_equal(zero_marked, 0)
        sims.append(sim[keep])
        gt_ids.append(g.ids)
        tr_ids.append(k.ids)
        gt_dets.append(np.column_stack([g.xyxy[:, :2], g.xyxy[:, 2:] - g.xyxy[:, :2]]))
        tr_dets.append(np.column_stack([k.xyxy[:, :2], k.xyxy[:, 2:] - k.xyxy[:, :2]]))
        num_gt_dets += len(g)
        num_tracker_dets += len(k)
    gt_ids, num_gt_ids = _relabel(gt_ids)
    tr_ids, num_tracker_ids = _relabel(tr_ids)
    return {
        "num_timesteps": len(gt),
        "num_gt_ids": num_gt_ids,
        "num_tracker_ids": num_tracker_ids,
        "num_gt_dets": num_gt_dets,
        "num_tracker_dets": num_tracker_dets,
        "gt_ids": gt_ids,
        "tracker_ids": tr_ids,
        "gt_dets": gt_dets,  # xywh, as TrackEval holds them (not read by these metrics)
        "tracker_dets": tr_dets,
        "similarity_scores": sims,
        "seq": "heedful",
    }


def tracking_metrics(
    gt: Sequence[MotFrame], tracker: Sequence[MotFrame], ignored: Sequence[np.ndarray] | None = None
) -> dict[str, float | int]:
    """TrackEval's HOTA, CLEAR and Identity metrics of ``tracker`` against ``gt``, per frame.

    ``gt[i]`` and ``tracker[i]`` are the same video frame (equal lengths required); ``ignored``
    are the ``conf`` 0 boxes (``MotSequence.ignored``), treated as TrackEval's MOT15 preprocessing
    treats them (module docstring: they change nothing). IoU threshold 0.5 for CLEAR and Identity.

    Returns ratios on a 0-1 scale: ``mota``, ``motp`` (mean IoU of the CLEAR matches), ``idf1``,
    ``idp``, ``idr``, ``hota``, ``deta``, ``assa`` (HOTA's means over its 19 alpha thresholds
    0.05..0.95, i.e. TrackEval's final HOTA), and counts: ``idsw``, ``fp``, ``fn``, ``tp`` (CLEAR's),
    ``gt_dets``, ``tracker_dets``.
    """
    if len(gt) != len(tracker):
        raise ValueError(
            f"gt has {len(gt)} frames but tracker has {len(tracker)}; they must be the same frames"
        )
    if ignored is not None and len(ignored) != len(gt):
        raise ValueError(f"ignored has {len(ignored)} frames but gt has {len(gt)}")
    try:
        from trackeval.datasets._base_dataset import _BaseDataset
        from trackeval.metrics import CLEAR, HOTA, Identity
    except ImportError as e:
        raise ImportError(_TRACKEVAL_MISSING) from e

    data = _mot15_data(gt, tracker, ignored, _BaseDataset._calculate_box_ious)
    config = {"THRESHOLD": _THRESHOLD, "PRINT_CONFIG": False}
    with contextlib.redirect_stdout(io.StringIO()):
        hota = HOTA().eval_sequence(data)
        clear = CLEAR(dict(config)).eval_sequence(data)
        ident = Identity(dict(config)).eval_sequence(data)
    return {
        "mota": float(clear["MOTA"]),
        "motp": float(clear["MOTP"]),
        "idf1": float(ident["IDF1"]),
        "idp": float(ident["IDP"]),
        "idr": float(ident["IDR"]),
        "hota": float(np.mean(hota["HOTA"])),
        "deta": float(np.mean(hota["DetA"])),
        "assa": float(np.mean(hota["AssA"])),
        "idsw": int(clear["IDSW"]),
        "fp": int(clear["CLR_FP"]),
        "fn": int(clear["CLR_FN"]),
        "tp": int(clear["CLR_TP"]),
        "gt_dets": int(data["num_gt_dets"]),
        "tracker_dets": int(data["num_tracker_dets"]),
    }
