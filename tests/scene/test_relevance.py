"""The log-odds update of task relevance and :class:`TaskRelevance` on hand-made scene states."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from heedful.layouts import COCO17
from heedful.scene.objectives import PROFILES
from heedful.scene.relevance import (
    RelevanceParams,
    SceneState,
    TaskRelevance,
    UniformRelevance,
    engagement,
    logit,
    posterior,
    sigmoid,
    target_deviation,
    update_deviation,
)

P = RelevanceParams()
PERSON = np.array([200.0, 100.0, 320.0, 400.0])  # s = 300
CUP = np.array([330.0, 250.0, 360.0, 290.0])
BOOK = np.array([560.0, 20.0, 610.0, 60.0])
unit = st.floats(0.0, 1.0)


def _pose(wrist: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray]:
    xy, conf = np.zeros((17, 2)), np.zeros(17)
    if wrist is not None:
        xy[COCO17.index("left_wrist")], conf[COCO17.index("left_wrist")] = wrist, 0.9
    return xy, conf


def state(t: float, wrist: tuple[float, float] | None = (345.0, 270.0), person: bool = True) -> SceneState:
    boxes = [PERSON, CUP, BOOK] if person else [CUP, BOOK]
    names = ["person", "cup", "book"] if person else ["cup", "book"]
    ids = [1, 2, 3] if person else [2, 3]
    return SceneState(
        t=t,
        track_ids=np.array(ids),
        xyxy=np.array(boxes),
        class_name=np.array(names, dtype=object),
        moving=np.zeros(len(ids), bool),
        poses={1: _pose(wrist)} if person else {},
        layout_name="coco17",
    )


# -- the update ------------------------------------------------------------------------------------
@given(
    st.lists(unit, min_size=5, max_size=5),
    st.lists(unit, min_size=5, max_size=5),
    unit,
    st.floats(-5, 5),
    unit,
)
def test_update_is_monotone_in_evidence(
    e1: list[float], e2: list[float], a: float, d: float, dt: float
) -> None:
    """More of any evidence term never lowers the target, the updated log-odds or the relevance."""
    lo = {k: np.array(min(x, y)) for k, x, y in zip(P.weights, e1, e2)}
    hi = {k: np.array(max(x, y)) for k, x, y in zip(P.weights, e1, e2)}

    def target(e: dict[str, np.ndarray]) -> np.ndarray:
        q = max(e["proximity"], e["gaze"])
        return target_deviation(engagement(e, P.weights), q, a, P.gain, P.neglect)

    t_lo, t_hi = target(lo), target(hi)
    assert t_lo <= t_hi + 1e-12
    d_lo = update_deviation(d, t_lo, dt, P.tau_rise_s, P.tau_fall_s)
    d_hi = update_deviation(d, t_hi, dt, P.tau_rise_s, P.tau_fall_s)
    assert d_lo <= d_hi + 1e-12
    assert posterior(0.3, d_lo, P.limit) <= posterior(0.3, d_hi, P.limit) + 1e-12


@given(st.floats(-50, 50), st.floats(0, 1))
def test_relevance_is_bounded(d: float, prior: float) -> None:
    r = float(posterior(prior, d, P.limit))
    assert sigmoid(-P.limit) - 1e-12 <= r <= sigmoid(P.limit) + 1e-12
    assert 0.0 < r < 1.0


def test_engagement_is_a_clipped_weighted_sum() -> None:
    terms = {"contact": np.array([1.0, 0.0]), "proximity": np.array([1.0, 0.5]), "gaze": np.array([1.0, 0.0])}
    assert engagement(terms, P.weights).tolist() == pytest.approx([0.85, 0.15])
    assert engagement({k: np.ones(1) for k in P.weights}, P.weights)[0] == 1.0


def test_no_evidence_decays_to_the_prior() -> None:
    d, prior = np.array(2.5), 0.3
    values = []
    for _ in range(600):  # 20 s at 30 FPS
        d = update_deviation(
            d, target_deviation(0.0, 0.0, 0.0, P.gain, P.neglect), 1 / 30, P.tau_rise_s, P.tau_fall_s
        )
        values.append(float(posterior(prior, d, P.limit)))
    assert np.all(np.diff(values) <= 0)
    assert values[-1] == pytest.approx(prior, abs=1e-4)
    assert float(d) == pytest.approx(2.5 * math.exp(-20 / P.tau_fall_s))


def test_update_does_not_depend_on_the_frame_rate() -> None:
    for target in (2.0, -1.0):
        ends = []
        for fps in (10, 30, 60):
            d = np.array(0.5)
            for _ in range(fps):  # one second
                d = update_deviation(d, target, 1 / fps, P.tau_rise_s, P.tau_fall_s)
            ends.append(float(d))
        assert ends == pytest.approx([ends[0]] * 3)
        tau = P.tau_rise_s if target > 0.5 else P.tau_fall_s
        assert ends[0] == pytest.approx(target + (0.5 - target) * math.exp(-1 / tau))


# -- TaskRelevance -------------------------------------------------------------------------------
def test_a_held_cup_rises_and_decays_back_when_the_person_leaves() -> None:
    model = TaskRelevance("generic")
    first = model.relevance(state(0.0))
    assert first.tolist() == pytest.approx([1.0, 0.3, 0.3])  # the priors: dt = 0
    cup = [model.relevance(state(k / 30))[1] for k in range(1, 31)]
    assert np.all(np.diff(cup) > 0) and cup[-1] > 0.75
    assert model.last_evidence[2]["contact"] == 1.0 and model.last_evidence[2]["proximity"] == 1.0
    assert 0.2 < model.last[3] < 0.23  # the far book is neglected: falling, not out of the set yet
    assert model.relevant_ids() == [1, 2, 3]
    after = [model.relevance(state(1 + k / 30, person=False))[0] for k in range(1, 301)]
    assert np.all(np.diff(after) < 0) and after[-1] == pytest.approx(0.3, abs=0.01)


def test_person_box_without_hands_gives_weaker_evidence() -> None:
    with_hands, without = TaskRelevance(), TaskRelevance()
    for k in range(30):
        r_hands = with_hands.relevance(state(k / 30))[1]
        r_box = without.relevance(state(k / 30, wrist=None))[1]
    assert 0.3 < r_box < r_hands
    assert without.last_evidence[2]["proximity"] == pytest.approx(
        0.5 * math.exp(-10 / (0.15 * 300)), abs=1e-4
    )


def test_people_keep_their_prior_unless_configured() -> None:
    assert TaskRelevance().relevance(state(0.0))[0] == 1.0
    free = TaskRelevance(params=RelevanceParams(people_fixed=False))
    assert free.relevance(state(0.0))[0] == pytest.approx(sigmoid(P.limit))


def test_changing_the_objective_is_an_event_that_reevaluates() -> None:
    model = TaskRelevance("eating")
    for k in range(10):
        model.relevance(state(k / 30))
    cup_eating, book_eating = model.last[2], model.last[3]
    model.set_objective("reading")
    assert model.events == [{"t": 9 / 30, "event": "objective", "from": "eating", "to": "reading"}]
    assert model.last[2] < 0.2 < cup_eating and model.last[3] > 0.2 > book_eating  # at once
    assert model.objective is PROFILES["reading"]
    assert model.relevance(state(10 / 30))[2] > 0.2


def test_uniform_relevance_and_logit() -> None:
    assert UniformRelevance().relevance(state(0.0)).tolist() == [1.0, 1.0, 1.0]
    assert float(logit(0.5)) == 0.0 and float(sigmoid(logit(0.2))) == pytest.approx(0.2)
    with pytest.raises(ValueError, match="threshold"):
        RelevanceParams(threshold=2.0)
    with pytest.raises(ValueError, match="weights"):
        RelevanceParams(weights={"smell": 1.0})
