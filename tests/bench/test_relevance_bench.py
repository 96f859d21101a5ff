"""Relevance in the benchmark: ``heedful-uniform`` against ``heedful``, and the relevant-set box metric."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hand_traces import make_trace

import heedful.bench.run as bench_run
from heedful.bench.metrics import evaluate, relevant_references
from heedful.bench.needs import Needs, compute_needs
from heedful.bench.report import markdown
from heedful.bench.trace import Trace, record_trace
from heedful.io.sources import ArraySource
from heedful.pipeline import FrameRecord
from heedful.runtime.replay import SimFrame
from heedful.scene.objectives import Objective
from heedful.scene.relevance import TaskRelevance, UniformRelevance
from heedful.scene.trace_relevance import relevance_over_trace
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose

A, B = (0.0, 0.0, 100.0, 200.0), (10.0, 0.0, 110.0, 200.0)  # IoU(A, B) = 90 / 110
C, C2 = (300.0, 300.0, 320.0, 340.0), (302.0, 300.0, 322.0, 340.0)  # IoU(C, C2) = 720 / 880
D, D2 = (400.0, 300.0, 420.0, 340.0), (405.0, 300.0, 425.0, 340.0)  # IoU(D, D2) = 600 / 1000
E = (500.0, 100.0, 520.0, 140.0)
# the task: people (1.0) and bottles (0.9) matter, cups (0.01) do not; the evidence moves a prior by at
# most G = 3 up and N = 1 down in log-odds, so bottles stay > 0.62 and cups < 0.17: relevant sets by hand
BOTTLES = Objective("bottles", {"bottle": 0.9, "cup": 0.01}, default=0.01)


def _hand_trace() -> Trace:
    """Frame 0 a person; 1-2 the person, a bottle and a cup; 3 a faint bottle, the cup and a confident
    bottle E the always-run tracker holds no track for (not relevant: it has no relevance)."""
    person, bottle, cup = (A, 1, "person"), (C, 2, "bottle"), (D, 3, "cup")
    three = {
        "dets": [(A, 0.9, "person"), (C, 0.8, "bottle"), (D, 0.7, "cup")],
        "tracks": [person, bottle, cup],
    }
    return make_trace(
        [
            {"dets": [(A, 0.9, "person")], "tracks": [person]},
            three,
            three,
            {"dets": [(C, 0.4, "bottle"), (D, 0.9, "cup"), (E, 0.9, "bottle")], "tracks": [bottle, cup]},
        ],
        layout=None,
    )


def _track(tid: int, box: tuple[float, ...], name: str) -> dict:
    return {"id": tid, "xyxy": list(box), "class": name, "class_id": 0, "score": 0.9, "measured": True}


def _stream(cup: tuple[float, ...] = D2) -> list[SimFrame]:
    """The policy's tracks: nothing on frame 0; frame 1 the person off by 10 px, the bottle by 2 px,
    the cup exact; frame 2 the person exact, no bottle, the cup at ``cup``; frame 3 bottle and cup exact."""
    tracks = [
        [],
        [_track(1, B, "person"), _track(2, C2, "bottle"), _track(3, D, "cup")],
        [_track(1, A, "person"), _track(3, cup, "cup")],
        [_track(2, C, "bottle"), _track(3, D, "cup")],
    ]
    return [
        SimFrame(
            k, k / 10.0, [], [], [], [], [], 0.0, {}, {}, FrameRecord(k, k / 10.0, [], {}, tr, None, 0.0)
        )
        for k, tr in enumerate(tracks)
    ]


def _needs() -> Needs:
    return Needs(np.zeros(4, bool), np.zeros(4, bool), {})


def test_the_relevant_references_of_a_hand_made_trace() -> None:
    trace = _hand_trace()
    frames = relevance_over_trace(trace, BOTTLES)
    assert [f.relevant_ids for f in frames] == [{1}, {1, 2}, {1, 2}, {2}]
    # detection rows: f0 A | f1 A C D | f2 A C D | f3 C(faint) D E
    expected = [True, True, True, False, True, True, False, True, False, False]
    assert relevant_references(trace, frames).tolist() == expected
    # every track relevant (uniform): still not E, which has no track
    uniform = relevance_over_trace(trace, Objective("all", default=1.0))
    assert relevant_references(trace, uniform).tolist() == [True] * 8 + [True, False]
    with pytest.raises(ValueError, match="3 frames"):
        relevant_references(trace, frames[:3])


def test_stream_box_iou_relevant_by_hand() -> None:
    trace = _hand_trace()
    relevant = relevant_references(trace, relevance_over_trace(trace, BOTTLES))
    m = evaluate(_stream(), trace, _needs(), relevant=relevant)
    # confident references: f0 A; f1 A C D; f2 A C D; f3 D E (the faint bottle is none): 9, of which
    # the relevant are A (f0, f1, f2) and C (f1, f2): 5. Matches: f1 A-B, C-C2, D-D; f2 A-A, D-D2; f3 D-D
    assert m["stream_box_iou"] == pytest.approx((90 / 110 + 720 / 880 + 1 + 1 + 0.6 + 1) / 6)
    assert m["stream_box_miss_rate"] == pytest.approx(3 / 9)  # f0 A, f2 C, f3 E
    assert m["stream_box_iou_relevant"] == pytest.approx((90 / 110 + 720 / 880 + 1) / 3)
    assert m["stream_box_miss_rate_relevant"] == pytest.approx(2 / 5)  # f0 A, f2 C
    assert m["stream_box_relevant_share"] == pytest.approx(5 / 9)
    json.dumps(m, allow_nan=False)


def test_irrelevant_objects_do_not_move_the_relevant_figures() -> None:
    trace = _hand_trace()
    relevant = relevant_references(trace, relevance_over_trace(trace, BOTTLES))
    good, lost = (
        evaluate(_stream(cup), trace, _needs(), relevant=relevant) for cup in (D, (0.0, 400.0, 9.0, 409.0))
    )
    assert good["stream_box_iou"] != lost["stream_box_iou"]
    assert good["stream_box_miss_rate"] < lost["stream_box_miss_rate"]  # the cup lost on frame 2
    for key in ("stream_box_iou_relevant", "stream_box_miss_rate_relevant", "stream_box_relevant_share"):
        assert good[key] == lost[key]
    # with every reference relevant the restricted figures are the full ones
    everything = evaluate(_stream(), trace, _needs(), relevant=np.ones(len(trace.det_score), bool))
    assert everything["stream_box_iou_relevant"] == everything["stream_box_iou"]
    assert everything["stream_box_miss_rate_relevant"] == everything["stream_box_miss_rate"]


def test_without_a_relevant_set_the_relevant_figures_are_none() -> None:
    trace = _hand_trace()
    m = evaluate(_stream(), trace, _needs())
    assert m["stream_box_iou_relevant"] is None and m["stream_box_miss_rate_relevant"] is None
    assert m["stream_box_relevant_share"] is None
    none = evaluate(_stream(), trace, _needs(), relevant=np.zeros(len(trace.det_score), bool))
    assert none["stream_box_iou_relevant"] is None and none["stream_box_relevant_share"] == 0.0
    with pytest.raises(ValueError, match="entries"):
        evaluate(_stream(), trace, _needs(), relevant=np.ones(3, bool))


# -- heedful and heedful-uniform on a simulated stream ------------------------------------------------

FPS = 30.0
SECONDS = 3.0
COSTS = {"detector": 50.0, "pose": 50.0}
# a still person and three moving cups: the cups' track gains are most of the detector's gain
ACTORS = [
    Actor("person", (40, 40), (40, 90)),
    Actor("cup", (200, 150), (16, 20), velocity=(-30, 10), class_id=41),
    Actor("cup", (150, 60), (16, 20), velocity=(20, 15), class_id=41),
    Actor("cup", (250, 100), (16, 20), velocity=(-10, -20), class_id=41),
]


@pytest.fixture(scope="module")
def cups() -> tuple[SyntheticScene, Trace]:
    scene = SyntheticScene(width=320, height=240, fps=FPS, actors=ACTORS)
    source = ArraySource([(f.t, f.image) for f in scene.frames(SECONDS)], source_fps=FPS, name="cups")
    return scene, record_trace(source, TruthDetector(scene), TruthPose(scene), progress=False)


def _replay(scene: SyntheticScene, trace: Trace, policy: str, objective: str | Objective) -> list[SimFrame]:
    return bench_run.replay(
        trace,
        policy,
        compute_needs(trace),
        costs=COSTS,
        objective=objective,
        frames=scene.frames(SECONDS),
        charge_scheduler=False,  # deterministic: the loop's wall time does not move the clock
    )


def _detector_frames(frames: list[SimFrame]) -> list[int]:
    return [f.index for f in frames if "detector" in f.started]


def _cup_relevance(frames: list[SimFrame]) -> set[float]:
    return {t["relevance"] for f in frames[10:] for t in f.record.tracks if t["class"] == "cup"}


@pytest.mark.parametrize(
    ("policy", "model"),
    [
        ("heedful", TaskRelevance),
        ("heedful@2", TaskRelevance),
        ("heedful-paper", TaskRelevance),
        ("heedful-frame", TaskRelevance),
        ("heedful-uniform", UniformRelevance),
        ("heedful-uniform@8", UniformRelevance),
        ("parallel", type(None)),
        ("oracle", type(None)),
    ],
)
def test_which_policies_run_with_the_relevance_model(policy: str, model: type) -> None:
    chosen = bench_run.relevance_for(policy, "reading")
    assert isinstance(chosen, model)
    if isinstance(chosen, TaskRelevance):
        assert chosen.objective.name == "reading"
        assert bench_run.relevance_for(policy, "reading") is not chosen  # a fresh model per replay


def test_heedful_uniform_ignores_the_objective(cups: tuple[SyntheticScene, Trace]) -> None:
    scene, trace = cups
    objectives = {"generic": "generic", "reading": "reading", "bottles": BOTTLES}
    runs = {name: _replay(scene, trace, "heedful-uniform", obj) for name, obj in objectives.items()}
    starts = {name: _detector_frames(f) for name, f in runs.items()}
    assert starts["generic"] == starts["reading"] == starts["bottles"]
    poses = {name: [f.pose_started for f in frames] for name, frames in runs.items()}
    assert poses["generic"] == poses["reading"] == poses["bottles"]
    assert {t["relevance"] for f in runs["reading"] for t in f.record.tracks} == {1.0}


def test_heedful_weights_its_gains_by_the_objective(cups: tuple[SyntheticScene, Trace]) -> None:
    scene, trace = cups
    uniform = _replay(scene, trace, "heedful-uniform", "generic")
    reading = _replay(scene, trace, "heedful", "reading")  # cups ruled out: r ~ 0.01
    generic = _replay(scene, trace, "heedful", "generic")  # ignored objects: r -> 0.14-0.3
    eating = _replay(scene, trace, "heedful", "eating")  # the task's objects: r ~ 0.75-0.85
    assert max(_cup_relevance(reading)) < 0.02
    assert 0.1 < min(_cup_relevance(generic)) and max(_cup_relevance(generic)) < 0.3
    assert min(_cup_relevance(eating)) > 0.7
    n = {
        name: len(_detector_frames(f))
        for name, f in (("uniform", uniform), ("reading", reading), ("generic", generic))
    }
    assert n["reading"] < n["generic"] < n["uniform"]
    # the first frames, before any decision differs, have the same state: the gains differ by r only
    # (the person's term, r = 1, is the same; the cups', the other class' half of the class-mean
    # box AP each box's credit is a share of (Config.credit_share "metric"), shrinks 100-fold)
    assert [f.started for f in uniform[:4]] == [f.started for f in reading[:4]]
    d_uniform, d_reading = uniform[3].record.decisions["detector"], reading[3].record.decisions["detector"]
    assert 0 < d_reading.terms["tracks"] < 0.6 * d_uniform.terms["tracks"]
    assert d_reading.terms["discovery"] == pytest.approx(d_uniform.terms["discovery"])
    # people keep r = 1: until the detector's schedules part (after which the boxes the poses are
    # carried with differ), the pose module sees the same gains and makes the same decisions
    part = next(i for i, (u, g) in enumerate(zip(uniform, reading)) if u.started != g.started)
    assert part >= 4 and any(f.pose_started for f in reading[:part])
    for u, g in zip(uniform[:part], reading[:part]):
        assert u.pose_started == g.pose_started
        pu, pg = u.record.decisions.get("pose"), g.record.decisions.get("pose")
        if pu is not None and pg is not None:
            assert pg.gain == pytest.approx(pu.gain)


def test_bench_reports_both_policies_and_the_relevant_set(
    cups: tuple[SyntheticScene, Trace], monkeypatch: pytest.MonkeyPatch
) -> None:
    scene, trace = cups
    assert bench_run.POLICIES.index("heedful-uniform") == bench_run.POLICIES.index("heedful") + 1
    assert bench_run.SWEEPS["heedful-uniform"] == [
        p.replace("heedful", "heedful-uniform") for p in bench_run.SWEEPS["heedful"]
    ]
    monkeypatch.setattr(bench_run, "frames_of", lambda _trace: scene.frames(SECONDS))
    sweeps = {"heedful-uniform": ["heedful-uniform@2", "heedful-uniform@8"]}
    clip, _ = bench_run.bench_trace(
        trace, ["heedful", "heedful-uniform"], sweeps, costs=COSTS, objective="reading"
    )
    rel = clip["relevance"]
    assert rel["objective"] == "reading" and rel["by_class"]["cup"][0] == 0
    assert rel["by_class"]["person"][0] == rel["by_class"]["person"][1] > 0
    assert rel["relevant_share"] == pytest.approx(rel["by_class"]["person"][1] / rel["boxes"])
    h, u = clip["policies"]["heedful"], clip["policies"]["heedful-uniform"]
    assert h["compute_ms_per_s"] < u["compute_ms_per_s"]
    for m in (h, u):
        assert m["stream_box_relevant_share"] == pytest.approx(rel["relevant_share"])
        assert m["stream_box_iou_relevant"] is not None
    assert [p["policy"] for p in clip["curves"]["heedful-uniform"]] == sweeps["heedful-uniform"]
    assert "stream_box_iou_relevant" in clip["curves"]["heedful-uniform"][0]
    text = markdown({"clips": {"cups": clip}})
    assert "box IoU relevant" in text and "Objective `reading`" in text and "cup 0/" in text
    json.dumps(clip, allow_nan=False)
