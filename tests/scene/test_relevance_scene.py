"""Task relevance in the scheduling loop on a synthetic scene: a person holding a cup, a book on a far
shelf. With ``eating`` the cup is relevant and the book is not; with ``reading`` the reverse."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.bench.trace import record_trace
from heedful.layouts import COCO17
from heedful.pipeline import Pipeline
from heedful.scene.relevance import SceneState, TaskRelevance
from heedful.scene.trace_relevance import relevance_over_trace
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose

CUP_CENTRE = (345.0, 270.0)


class HandPose(TruthPose):
    """TruthPose, with the left wrist on the cup, the right wrist at the hip and the head turned
    down toward the cup (nose 25 px from the ear midpoint, past the 0.05 s of a confident direction)."""

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy, conf = super()._estimate_one(image, box)
        at = COCO17.index
        nose = np.array([270.0, 145.0])
        back = nose - 25.0 * np.array([0.6, 0.8])  # the head looks along (0.6, 0.8), at the cup
        xy[at("left_wrist")], xy[at("right_wrist")] = CUP_CENTRE, (215.0, 330.0)
        xy[at("nose")], xy[at("left_ear")], xy[at("right_ear")] = nose, back, back
        xy[at("left_eye")] = xy[at("right_eye")] = nose - 8.0 * np.array([0.6, 0.8])
        return xy, conf


def _scene() -> SyntheticScene:
    return SyntheticScene(
        actors=[
            Actor("person", (200, 100), (120, 300), class_id=0, color=(60, 160, 220)),
            Actor("cup", (330, 250), (30, 40), class_id=41, color=(220, 60, 60)),
            Actor("book", (560, 20), (50, 40), class_id=73, color=(60, 200, 60)),
        ]
    )


def _run(objective: str, seconds: float = 2.0) -> tuple[TaskRelevance, list[dict]]:
    scene = _scene()
    model = TaskRelevance(objective)
    pipeline = Pipeline(TruthDetector(scene), HandPose(scene), relevance=model)
    return model, [pipeline.step(frame).to_dict() for frame in scene.frames(seconds)]


def _series(records: list[dict], cls: str) -> tuple[np.ndarray, np.ndarray]:
    tracks = [next(t for t in r["tracks"] if t["class"] == cls) for r in records]
    return np.array([t["relevance"] for t in tracks]), np.array([t["relevant"] for t in tracks])


FEW = 3  # frames: a new track is born at the new-object relevance (1.0), the model sees it next frame


def test_eating_cup_in_hand_relevant_far_book_not() -> None:
    model, records = _run("eating")
    cup, cup_set = _series(records, "cup")
    book, book_set = _series(records, "book")
    assert cup_set[FEW:].all() and cup[-1] > 0.95 and cup[-1] > cup[FEW]
    assert not book_set[FEW:].any() and (book[FEW:] < 0.2).all()
    cup_id = records[-1]["tracks"][[t["class"] for t in records[-1]["tracks"]].index("cup")]["id"]
    assert model.last_evidence[cup_id]["contact"] == 1.0 and model.last_evidence[cup_id]["gaze"] > 0.8
    assert all(t["relevant"] for t in records[-1]["tracks"] if t["class"] == "person")


def test_reading_the_reverse() -> None:
    _, records = _run("reading")
    cup, cup_set = _series(records, "cup")
    book, book_set = _series(records, "book")
    assert book_set[FEW:].all() and (book[FEW:] > 0.5).all()
    assert not cup_set[FEW:].any() and cup.max(initial=0.0, where=np.arange(len(cup)) >= FEW) < 0.2
    assert cup[-1] > cup[FEW]  # the evidence still raises it, within the excluded class' bound


def test_generic_evidence_raises_the_cup_and_lowers_the_book() -> None:
    _, records = _run("generic", seconds=3.0)
    cup, _ = _series(records, "cup")
    book, book_set = _series(records, "book")
    assert 0.3 < cup[1] < 0.4 and (cup[15:] > 0.6).all()  # from the prior to > 0.6 in half a second
    assert book[FEW] == pytest.approx(0.3, abs=0.02) and not book_set[-10:].any()


def test_relevance_over_a_trace_matches_the_objective() -> None:
    scene = _scene()
    trace = record_trace(list(scene.frames(1.0)), TruthDetector(scene), HandPose(scene), progress=False)
    names = dict(zip(trace.tracks(0).track_id.tolist(), trace.tracks(0).class_name.tolist()))
    ids = {v: k for k, v in names.items()}
    for objective, relevant, not_relevant in (("eating", "cup", "book"), ("reading", "book", "cup")):
        frames = relevance_over_trace(trace, objective)
        assert len(frames) == len(trace)
        assert all({ids["person"], ids[relevant]} <= f.relevant_ids for f in frames[1:])
        assert all(ids[not_relevant] not in f.relevant_ids for f in frames)
        assert frames[-1].to_dict()["relevant"] == sorted({ids["person"], ids[relevant]})


class _Quarter:
    """r = 0.25 for every track, without a threshold of its own."""

    def relevance(self, state: SceneState) -> np.ndarray:
        return np.full(len(state.track_ids), 0.25)


class _StrictQuarter(_Quarter):
    threshold = 0.3


@pytest.mark.parametrize("model, relevant", [(_Quarter(), True), (_StrictQuarter(), False)])
def test_records_use_the_model_threshold_or_0_2(model: _Quarter, relevant: bool) -> None:
    scene = _scene()
    pipeline = Pipeline(TruthDetector(scene), None, relevance=model)
    last = [pipeline.step(f).to_dict() for f in scene.frames(0.2)][-1]
    assert [t["relevance"] for t in last["tracks"]] == [0.25] * 3
    assert [t["relevant"] for t in last["tracks"]] == [relevant] * 3
