"""MOTChallenge labels and TrackEval's tracking metrics: hand-derived answers on synthetic tracks,
TrackEval's own MOT15 file pipeline as the reference for the data dict, the real MOT15 sequences."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from heedful.bench.mot import (
    MotError,
    MotFrame,
    MotSequence,
    check_length,
    load_mot_sequence,
    parse_gt_option,
    read_mot_txt,
    tracking_metrics,
    write_mot_txt,
)
from heedful.paths import data_root

pytest.importorskip("trackeval")

T = 10
BOX_A = (0.0, 0.0, 10.0, 20.0)
BOX_B = (100.0, 0.0, 110.0, 20.0)
BOX_C = (200.0, 0.0, 210.0, 20.0)
GHOST = (300.0, 300.0, 310.0, 320.0)


def _frame(*pairs: tuple[int, tuple[float, float, float, float]]) -> MotFrame:
    if not pairs:
        return MotFrame.empty()
    return MotFrame(np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs], dtype=float))


def _two_people() -> list[MotFrame]:
    return [_frame((1, BOX_A), (2, BOX_B)) for _ in range(T)]


# ------------------------------------------------------------------------------- metrics, by hand


def test_perfect_tracking() -> None:
    gt = _two_people()
    trk = [_frame((7, BOX_A), (9, BOX_B)) for _ in range(T)]  # other ids, same identities
    m = tracking_metrics(gt, trk)
    assert set(m) == {
        "mota", "motp", "idf1", "idp", "idr", "hota", "deta", "assa",
        "idsw", "fp", "fn", "tp", "gt_dets", "tracker_dets",
    }  # fmt: skip
    assert m["mota"] == 1.0 and m["idf1"] == 1.0 and m["hota"] == 1.0
    assert m["motp"] == 1.0 and m["deta"] == 1.0 and m["assa"] == 1.0
    assert m["idp"] == 1.0 and m["idr"] == 1.0
    assert (m["tp"], m["fp"], m["fn"], m["idsw"]) == (20, 0, 0, 0)
    assert (m["gt_dets"], m["tracker_dets"]) == (20, 20)
    assert all(isinstance(m[k], int) for k in ("idsw", "fp", "fn", "tp", "gt_dets", "tracker_dets"))
    assert all(isinstance(m[k], float) for k in ("mota", "motp", "idf1", "hota"))


def test_missed_person_on_half_the_frames() -> None:
    gt = _two_people()
    trk = [_frame((1, BOX_A), (2, BOX_B)) if t < 5 else _frame((1, BOX_A)) for t in range(T)]
    m = tracking_metrics(gt, trk)
    assert (m["tp"], m["fp"], m["fn"], m["idsw"]) == (15, 0, 5, 0)
    assert m["mota"] == 1 - m["fn"] / m["gt_dets"] == 0.75
    # IDTP 15, IDFN 5, IDFP 0
    assert m["idf1"] == pytest.approx(2 * 15 / (2 * 15 + 5))
    assert (m["idp"], m["idr"]) == (1.0, 0.75)
    # HOTA (IoU 1 at every alpha): DetA 15/20; AssA = (10 * 10/10 + 5 * 5/10) / 15 = 5/6
    assert m["deta"] == pytest.approx(0.75)
    assert m["assa"] == pytest.approx(5 / 6)
    assert m["hota"] == pytest.approx(math.sqrt(0.75 * 5 / 6))


def test_ghost_track() -> None:
    gt = _two_people()
    trk = [_frame((1, BOX_A), (2, BOX_B), (3, GHOST)) for _ in range(T)]
    m = tracking_metrics(gt, trk)
    assert (m["tp"], m["fp"], m["fn"], m["idsw"]) == (20, 10, 0, 0)
    assert m["mota"] == pytest.approx((20 - 10) / 20)
    assert m["tp"] / (m["tp"] + m["fp"]) == pytest.approx(2 / 3)  # CLEAR precision
    assert m["idp"] == pytest.approx(2 / 3) and m["idr"] == 1.0
    assert m["idf1"] == pytest.approx(2 * 20 / (2 * 20 + 10))
    assert m["deta"] == pytest.approx(2 / 3) and m["assa"] == 1.0
    assert m["hota"] == pytest.approx(math.sqrt(2 / 3))


def test_identity_swap() -> None:
    """Track 1 follows A and track 2 follows B for 6 frames, then they swap for the last 4.

    CLEAR: at the swap, the previous pairings have IoU 0, so A matches track 2 and B track 1:
    2 IDSW, MOTA = (20 - 0 - 2) / 20. Identity: best one-to-one A-1 (6 frames), B-2 (6): IDTP 12,
    IDFN 8, IDFP 8, IDF1 = 24 / 40. HOTA: A-1 and B-2 align 6 / (10 + 10 - 6), A-2 and B-1
    4 / 16; AssA = (2 * 6 * 6/14 + 2 * 4 * 4/16) / 20 = 5/14, DetA 1.
    """
    gt = _two_people()
    trk = [_frame((1, BOX_A), (2, BOX_B)) if t < 6 else _frame((1, BOX_B), (2, BOX_A)) for t in range(T)]
    m = tracking_metrics(gt, trk)
    assert (m["tp"], m["fp"], m["fn"], m["idsw"]) == (20, 0, 0, 2)
    assert m["mota"] == pytest.approx(0.9)
    assert m["idf1"] == pytest.approx(0.6)
    assert m["idp"] == pytest.approx(0.6) and m["idr"] == pytest.approx(0.6)
    assert m["deta"] == 1.0
    assert m["assa"] == pytest.approx(5 / 14)
    assert m["hota"] == pytest.approx(math.sqrt(5 / 14))
    assert m["idf1"] < 1.0


def test_motp_is_mean_iou_of_matches() -> None:
    gt = [_frame((1, BOX_A))]
    trk = [_frame((1, (0.0, 0.0, 10.0, 15.0)))]  # IoU 150 / 200
    m = tracking_metrics(gt, trk)
    assert m["motp"] == pytest.approx(0.75) and m["mota"] == 1.0
    # HOTA counts the match at alphas 0.05..0.75 (15 of 19): DetA = AssA = 15/19
    assert m["deta"] == pytest.approx(15 / 19) and m["hota"] == pytest.approx(15 / 19)


def test_ignored_rows_as_trackeval_mot15() -> None:
    """MOT15: conf 0 rows are dropped from the gt; tracker boxes on them stay and are FPs."""
    gt = _two_people()
    ignored = [np.array([BOX_C]) for _ in range(T)]
    on_ab = [_frame((1, BOX_A), (2, BOX_B)) for _ in range(T)]
    on_abc = [_frame((1, BOX_A), (2, BOX_B), (3, BOX_C)) for _ in range(T)]
    m = tracking_metrics(gt, on_ab, ignored)
    assert m["mota"] == 1.0 and m["gt_dets"] == 20 and m["fn"] == 0  # C not a miss
    m = tracking_metrics(gt, on_abc, ignored)
    assert (m["fp"], m["tracker_dets"]) == (10, 30)  # C's boxes not removed
    assert m["mota"] == pytest.approx(0.5)
    for trk in (on_ab, on_abc):
        assert tracking_metrics(gt, trk, ignored) == tracking_metrics(gt, trk)


def test_empty_cases() -> None:
    gt = _two_people()
    none = [MotFrame.empty() for _ in range(T)]
    m = tracking_metrics(gt, none)
    assert (m["fn"], m["tp"], m["mota"], m["hota"], m["idf1"]) == (20, 0, 0.0, 0.0, 0.0)
    m = tracking_metrics(none, gt)
    assert (m["fp"], m["gt_dets"], m["tracker_dets"]) == (20, 0, 20)


def test_input_errors() -> None:
    gt = _two_people()
    with pytest.raises(ValueError, match="gt has 10 frames but tracker has 9"):
        tracking_metrics(gt, gt[:9])
    with pytest.raises(ValueError, match="ignored has 3 frames"):
        tracking_metrics(gt, gt, [np.empty((0, 4))] * 3)
    twice = [_frame((1, BOX_A), (1, BOX_B))] + gt[1:]
    with pytest.raises(ValueError, match="tracker frame 0 has the same id more than once"):
        tracking_metrics(gt, twice)
    with pytest.raises(ValueError, match="1 ids but 2 boxes"):
        MotFrame(np.array([1]), np.array([BOX_A, BOX_B]))
    with pytest.raises(ValueError, match=r"shape \(n, 4\)"):
        MotFrame(np.array([1]), np.array([[1.0, 2.0, 3.0]]))


def test_missing_trackeval_message(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "trackeval", None)
    monkeypatch.setitem(sys.modules, "trackeval.metrics", None)
    monkeypatch.setitem(sys.modules, "trackeval.datasets._base_dataset", None)
    with pytest.raises(ImportError, match=r"trackeval is not installed: run `bash scripts/setup.sh`"):
        tracking_metrics(_two_people(), _two_people())


def test_trackeval_prints_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    tracking_metrics(_two_people(), _two_people())
    assert capsys.readouterr().out == ""


# ------------------------------------------------------- TrackEval's own MOT15 file pipeline as reference


def _write_seq(root: Path, name: str, length: int, rows: list[str]) -> Path:
    folder = root / name
    (folder / "gt").mkdir(parents=True)
    (folder / "seqinfo.ini").write_text(
        f"[Sequence]\nname={name}\nframeRate=25\nseqLength={length}\nimWidth=640\nimHeight=480\n"
    )
    (folder / "gt" / "gt.txt").write_text("".join(r + "\n" for r in rows))
    return folder


def _trackeval_reference(gt_root: Path, seq: str, tracker_txt: Path) -> dict[str, float | int]:
    """TrackEval's MotChallenge2DBox (BENCHMARK MOT15) reading the files, then the same metrics."""
    import contextlib
    import io

    from trackeval.datasets import MotChallenge2DBox
    from trackeval.metrics import CLEAR, HOTA, Identity

    cfg = {
        "GT_FOLDER": str(gt_root),
        "TRACKERS_FOLDER": str(tracker_txt.parent.parent.parent),
        "TRACKERS_TO_EVAL": [tracker_txt.parent.parent.name],
        "BENCHMARK": "MOT15",
        "SKIP_SPLIT_FOL": True,
        "SEQ_INFO": {seq: None},
        "PRINT_CONFIG": False,
    }
    with contextlib.redirect_stdout(io.StringIO()):
        ds = MotChallenge2DBox(cfg)
        raw = ds.get_raw_seq_data(tracker_txt.parent.parent.name, seq)
        data = ds.get_preprocessed_seq_data(raw, "pedestrian")
        hota = HOTA().eval_sequence(data)
        clear = CLEAR({"PRINT_CONFIG": False}).eval_sequence(data)
        ident = Identity({"PRINT_CONFIG": False}).eval_sequence(data)
    return {
        "mota": clear["MOTA"], "motp": clear["MOTP"], "idf1": ident["IDF1"], "idp": ident["IDP"],
        "idr": ident["IDR"], "hota": float(np.mean(hota["HOTA"])), "deta": float(np.mean(hota["DetA"])),
        "assa": float(np.mean(hota["AssA"])), "idsw": clear["IDSW"], "fp": clear["CLR_FP"],
        "fn": clear["CLR_FN"], "tp": clear["CLR_TP"], "gt_dets": data["num_gt_dets"],
        "tracker_dets": data["num_tracker_dets"],
    }  # fmt: skip


def _assert_same(ours: dict[str, float | int], ref: dict[str, float | int]) -> None:
    assert set(ours) == set(ref)
    for k in ref:
        assert ours[k] == pytest.approx(ref[k], abs=1e-12), k


def _xywh(b: tuple[float, float, float, float]) -> str:
    return f"{b[0]},{b[1]},{b[2] - b[0]},{b[3] - b[1]}"


def test_matches_trackeval_file_pipeline_with_conf0_rows(tmp_path: Path) -> None:
    rows = []
    for t in range(T):
        rows += [f"{t + 1},1,{_xywh(BOX_A)},1,-1,-1,-1", f"{t + 1},2,{_xywh(BOX_B)},1,-1,-1,-1"]
        rows.append(f"{t + 1},3,{_xywh(BOX_C)},0,-1,-1,-1")
    folder = _write_seq(tmp_path / "gt", "SYN", T, rows)
    seq = load_mot_sequence(folder)
    assert seq.num_boxes == 20 and seq.num_ignored == 10
    trk = [
        _frame((5, BOX_A), (6, (100.0, 2.0, 110.0, 22.0)), (7, BOX_C))
        if t < 6
        else _frame((6, BOX_A), (5, (101.0, 0.0, 111.0, 20.0)))
        for t in range(T)
    ]
    txt = tmp_path / "trk" / "mine" / "data" / "SYN.txt"
    write_mot_txt(txt, trk)
    ours = tracking_metrics(seq.frames, read_mot_txt(txt, seq.length), seq.ignored)
    ref = _trackeval_reference(tmp_path / "gt", "SYN", txt)
    _assert_same(ours, ref)
    assert ours["fp"] == 6 and ours["idsw"] == 2  # the boxes on the conf 0 person are FPs


# --------------------------------------------------------------------------------- write / read


def test_write_read_round_trip(tmp_path: Path) -> None:
    frames = [
        _frame((3, (1.234, 2.345, 11.0, 22.0)), (10, (50.0, 60.0, 70.5, 99.999))),
        MotFrame.empty(),
        _frame((3, (2.0, 3.0, 12.0, 23.0))),
    ]
    scores = [np.array([0.9, 0.456]), np.empty(0), np.array([1.0])]
    path = tmp_path / "out" / "seq.txt"
    write_mot_txt(path, frames, scores)
    lines = path.read_text().splitlines()
    assert lines == [
        "1,3,1.23,2.35,9.77,19.66,0.90,-1,-1,-1",
        "1,10,50.00,60.00,20.50,40.00,0.46,-1,-1,-1",
        "3,3,2.00,3.00,10.00,20.00,1.00,-1,-1,-1",
    ]
    back = read_mot_txt(path, length=3)
    assert len(back) == 3
    for a, b in zip(frames, back):
        np.testing.assert_array_equal(a.ids, b.ids)
        np.testing.assert_allclose(a.xyxy, b.xyxy, atol=0.011)
    assert [p.name for p in path.parent.iterdir()] == ["seq.txt"]  # no temporary left behind
    write_mot_txt(path, frames)  # no scores -> conf 1
    assert path.read_text().splitlines()[0] == "1,3,1.23,2.35,9.77,19.66,1.00,-1,-1,-1"
    with pytest.raises(MotError, match=r"line 3: frame 3 is outside 1..2"):
        read_mot_txt(path, length=2)
    with pytest.raises(MotError, match="does not exist"):
        read_mot_txt(tmp_path / "none.txt", length=2)


def test_write_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="negative track ids"):
        write_mot_txt(tmp_path / "a.txt", [_frame((-1, BOX_A))])
    with pytest.raises(ValueError, match="x2 >= x1"):
        write_mot_txt(tmp_path / "a.txt", [_frame((1, (10.0, 0.0, 0.0, 5.0)))])
    with pytest.raises(ValueError, match="scores has 2 entries but frames has 1"):
        write_mot_txt(tmp_path / "a.txt", [_frame((1, BOX_A))], [np.ones(1), np.ones(1)])
    assert not (tmp_path / "a.txt").exists() and list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------- real sequences


def _mot15() -> Path:
    root = data_root()
    if root is None or not (root / "gt" / "mot15").is_dir():
        pytest.skip("the MOT15 labels (../shared/data/gt/mot15) are absent")
    return root / "gt" / "mot15"


def test_load_pets09() -> None:
    seq = load_mot_sequence(_mot15() / "PETS09-S2L1")
    assert isinstance(seq, MotSequence)
    info = (seq.name, seq.length, seq.frame_rate, seq.width, seq.height)
    assert info == ("PETS09-S2L1", 795, 7.0, 768, 576)
    assert len(seq.frames) == len(seq.ignored) == 795
    assert seq.num_boxes + seq.num_ignored == 4650 and seq.num_ignored == 174
    assert len(np.unique(np.concatenate([f.ids for f in seq.frames]))) <= 19
    # the first row of gt.txt: 1,9,499,158,31.03,75.17,1,...
    first = seq.frames[0]
    i = int(np.flatnonzero(first.ids == 9)[0])
    np.testing.assert_allclose(first.xyxy[i], [499.0, 158.0, 499.0 + 31.03, 158.0 + 75.17])
    assert all(np.all(f.xyxy[:, 2:] > f.xyxy[:, :2]) for f in seq.frames)
    assert len(seq.person_boxes()) == 795
    check_length(seq, 795)


def test_load_tud_campus() -> None:
    seq = load_mot_sequence(_mot15() / "TUD-Campus")
    assert (seq.name, seq.length, seq.frame_rate, seq.width, seq.height) == ("TUD-Campus", 71, 25.0, 640, 480)
    assert (seq.num_boxes, seq.num_ignored) == (359, 0)
    assert len(np.unique(np.concatenate([f.ids for f in seq.frames]))) == 8


def test_pets09_perturbed_tracker_matches_trackeval(tmp_path: Path) -> None:
    """A damaged copy of the PETS09 labels (jitter, drops, a swap, a ghost, boxes on conf 0 rows)
    scores the same through tracking_metrics as through TrackEval's own MOT15 file pipeline."""
    root = _mot15()
    seq = load_mot_sequence(root / "PETS09-S2L1")
    rng = np.random.default_rng(0)
    trk = []
    for t, (f, ign) in enumerate(zip(seq.frames, seq.ignored)):
        ids = f.ids.copy()
        if t >= 400:
            ids = np.where(ids == 9, 15, np.where(ids == 15, 9, ids))
        keep = rng.random(len(ids)) > 0.1
        boxes = f.xyxy[keep] + rng.normal(0, 3, (int(keep.sum()), 4))
        boxes[:, 2:] = np.maximum(boxes[:, 2:], boxes[:, :2] + 1)
        ids = ids[keep]
        if t % 3 == 0:
            ids, boxes = np.append(ids, 1000), np.vstack([boxes, [10, 10, 40, 90]])
        if len(ign):
            ids, boxes = np.append(ids, 2000), np.vstack([boxes, ign[:1]])
        trk.append(MotFrame(ids, boxes))
    txt = tmp_path / "trk" / "noisy" / "data" / "PETS09-S2L1.txt"
    write_mot_txt(txt, trk)
    ours = tracking_metrics(seq.frames, read_mot_txt(txt, seq.length), seq.ignored)
    ref = _trackeval_reference(root, "PETS09-S2L1", txt)
    _assert_same(ours, ref)
    assert 0 < ours["mota"] < 1 and ours["idsw"] > 0 and ours["fp"] > 0 and ours["fn"] > 0


# --------------------------------------------------------------------------------- MotError cases


_INI = "[Sequence]\nname=S\nframeRate=10\nseqLength=3\nimWidth=64\nimHeight=48\n"


def _folder(tmp_path: Path, ini: str | None = _INI, gt: str | None = "1,1,0,0,5,5,1,-1,-1,-1\n") -> Path:
    folder = tmp_path / "S"
    folder.mkdir()
    if ini is not None:
        (folder / "seqinfo.ini").write_text(ini)
    if gt is not None:
        (folder / "gt").mkdir()
        (folder / "gt" / "gt.txt").write_text(gt)
    return folder


def test_load_minimal(tmp_path: Path) -> None:
    gt = "1,1,0,0,5,5,1,-1,-1,-1\n\n3,2,1.5,2.5,4,6,1\n3,1,1,1,2,2,0\n2,7,0,0,1,1,0.5,-1,-1,-1\n"
    seq = load_mot_sequence(_folder(tmp_path, gt=gt))
    assert (seq.name, seq.length, seq.frame_rate, seq.width, seq.height) == ("S", 3, 10.0, 64, 48)
    assert [f.ids.tolist() for f in seq.frames] == [[1], [], [2]]
    np.testing.assert_array_equal(seq.frames[2].xyxy, [[1.5, 2.5, 5.5, 8.5]])
    # conf 0 and (as TrackEval truncates conf to int) conf 0.5 are ignored rows
    assert [len(b) for b in seq.ignored] == [0, 1, 1]
    np.testing.assert_array_equal(seq.ignored[2], [[1.0, 1.0, 3.0, 3.0]])
    assert seq.frames[1].xyxy.shape == (0, 4)


def test_load_defaults_name_and_optional_fields(tmp_path: Path) -> None:
    seq = load_mot_sequence(_folder(tmp_path, ini="[Sequence]\nseqLength=2\n"))
    assert (seq.name, seq.frame_rate, seq.width, seq.height, seq.length) == ("S", None, None, None, 2)


@pytest.mark.parametrize(
    ("ini", "gt", "match"),
    [
        (None, "", r"seqinfo\.ini is missing"),
        (_INI, None, r"gt\.txt is missing"),
        ("[Other]\nx=1\n", "", r"no \[Sequence\] section"),
        ("[Sequence]\nname=S\n", "", "has no seqLength"),
        ("[Sequence]\nseqLength=many\n", "", r"seqLength='many' is not an integer"),
        ("[Sequence]\nseqLength=2.5\n", "", r"seqLength='2.5' is not an integer"),
        ("[Sequence]\nseqLength=0\n", "", "must be a positive"),
        ("not an ini", "", "cannot be parsed"),
        (_INI, "1,1,0,0,5,5,1\n1,2,0,0,5\n", r"gt\.txt, line 2: 5 columns, need at least 7"),
        (_INI, "1,1,0,0,5,5,1\n\n1,2,0,x,5,5,1\n", r"line 3: column 4 \(top\) is 'x', not a number"),
        (_INI, "1,1,0,0,5,5,1\n1,2,0,0,nan,5,1\n", r"line 2: column 5 \(width\) is 'nan'"),
        (_INI, "1,1,0,0,0,5,1\n", r"line 1: width 0.0 and height 5.0 must both be > 0"),
        (_INI, "1,1,0,0,5,-2,1\n", r"line 1: width 5.0 and height -2.0 must both be > 0"),
        (_INI, "1,1,0,0,5,5,1\n0,1,0,0,5,5,1\n", r"line 2: frame 0 is outside 1..3"),
        (_INI, "4,1,0,0,5,5,1\n", r"line 1: frame 4 is outside 1..3"),
        (_INI, "1.5,1,0,0,5,5,1\n", r"line 1: frame 1.5 is not a whole number"),
        (_INI, "1,1,0,0,5,5,1\n2,1,0,0,5,5,1\n1,1,3,3,5,5,0\n", r"line 3: id 1 appears twice in frame 1 \(first on line 1\)"),
    ],
)  # fmt: skip
def test_load_errors(tmp_path: Path, ini: str | None, gt: str | None, match: str) -> None:
    folder = _folder(tmp_path, ini=ini, gt=gt)
    with pytest.raises(MotError, match=match) as info:
        load_mot_sequence(folder)
    assert str(folder) in str(info.value)


def test_load_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(MotError, match=r"does not exist.*seqinfo\.ini and gt/gt\.txt"):
        load_mot_sequence(tmp_path / "nope")
    (tmp_path / "file").write_text("")
    with pytest.raises(MotError, match="is not a folder"):
        load_mot_sequence(tmp_path / "file")
    assert issubclass(MotError, ValueError)


def test_check_length(tmp_path: Path) -> None:
    seq = load_mot_sequence(_folder(tmp_path))
    check_length(seq, 3)
    with pytest.raises(MotError) as info:
        check_length(seq, 5)
    msg = str(info.value)
    assert "the video has 5 frames" in msg and "seqLength=3" in msg
    assert str(seq.folder / "seqinfo.ini") in msg


# --------------------------------------------------------------------------------- parse_gt_option


def test_parse_gt_option() -> None:
    assert parse_gt_option("PETS09-S2L1=../data/mot15/PETS09-S2L1") == (
        "PETS09-S2L1",
        Path("../data/mot15/PETS09-S2L1"),
    )
    assert parse_gt_option("clip=/a=b") == ("clip", Path("/a=b"))  # split at the first '='
    for bad in ("", "clip", "=dir", "clip=", " = ", "a/clip=dir"):
        with pytest.raises(ValueError, match="expected STEM=MOTDIR"):
            parse_gt_option(bad)
