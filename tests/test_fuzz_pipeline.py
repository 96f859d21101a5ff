"""Property-based fuzzing of the whole loop: hostile module outputs and timestamps, through the guards.

The detector and the pose module answer with whatever hypothesis draws: sane boxes, huge and
tiny and zero-area ones, duplicates, boxes far outside the frame, NaN and infinite rows, inverted
boxes, wrong shapes, not a result at all, or an exception; timestamps repeat and go backwards.
Whatever they do: ``Pipeline.step`` returns a record for every frame, every record serialises to
strict JSON, every track box and every reward and gain in the decisions is finite.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from heedful.config import Config
from heedful.layouts import COCO17
from heedful.modules.base import DetectorModule, PoseModule
from heedful.modules.guard import GuardParams
from heedful.pipeline import Pipeline
from heedful.types import Detections, Frame, Poses

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")
W, H = 64, 48
IMAGE = np.full((H, W, 3), 90, np.uint8)

value = st.one_of(
    st.floats(-1e6, 1e6, allow_nan=False),
    st.sampled_from([0.0, 1e-9, 32.0, 48.0, 64.0, float("nan"), float("inf"), -float("inf")]),
)


@st.composite
def detector_outputs(draw: st.DrawFn) -> object:
    kind = draw(st.sampled_from(["boxes", "boxes", "boxes", "raise", "list", "wrong_shape"]))
    if kind == "raise":
        return ValueError("backend exploded")
    if kind == "list":
        return [[1, 2, 3, 4]]
    n = draw(st.integers(0, 12))
    cols = 5 if kind == "wrong_shape" else 4
    xyxy = np.array([[draw(value) for _ in range(cols)] for _ in range(n)]).reshape(n, cols)
    if n and cols == 4 and draw(st.booleans()):
        xyxy = np.concatenate([xyxy, xyxy[:1]])  # a duplicate
    m = len(xyxy)
    d = Detections.empty()
    d.xyxy = xyxy
    d.score = np.array(
        [draw(st.one_of(st.floats(0, 1), st.sampled_from([1.5, -0.1, float("nan")]))) for _ in range(m)]
    )
    d.class_id = np.array([draw(st.integers(0, 2)) for _ in range(m)], dtype=np.int64)
    d.class_name = np.array(["person" if c == 0 else str(c) for c in d.class_id], dtype=object)
    d.track_id = np.full(m, -1)
    return d


class Scripted(DetectorModule):
    backend = "fuzz"

    def __init__(self, outputs: list[object]) -> None:
        super().__init__(prior_ms=5.0, warmup=0)
        self.outputs = outputs
        self.i = 0

    def __call__(self, frame: Frame) -> Detections:
        out = self.outputs[self.i % len(self.outputs)]
        self.i += 1
        if isinstance(out, Exception):
            raise out
        return out  # type: ignore[return-value]

    def _detect(self, image: np.ndarray) -> Detections:  # pragma: no cover - __call__ is scripted
        raise NotImplementedError


class RandomPose(PoseModule):
    """Keypoints from a seeded generator: sometimes NaN, far outside, the wrong count of people."""

    backend = "fuzz"
    layout = COCO17

    def __init__(self, seed: int) -> None:
        super().__init__(prior_ms=5.0, warmup=0)
        self.rng = np.random.default_rng(seed)

    def __call__(self, frame: Frame, boxes: np.ndarray, track_ids: np.ndarray | None = None) -> Poses:
        n = len(boxes) + (1 if self.rng.uniform() < 0.1 else 0)
        k = self.layout.num_keypoints
        out = Poses(np.zeros((n, k, 2)), np.zeros((n, k)), self.layout)
        out.xy = self.rng.choice(
            [0.0, 30.0, -1e6, 1e9, np.nan], size=(n, k, 2), p=[0.3, 0.5, 0.1, 0.05, 0.05]
        )
        out.confidence = self.rng.choice([0.0, 0.9, 1.0, 1.5], size=(n, k), p=[0.3, 0.5, 0.15, 0.05])
        return out

    def _estimate_one(
        self, image: np.ndarray, box: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError


@settings(
    max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
@given(
    outputs=st.lists(detector_outputs(), min_size=1, max_size=6),
    times=st.lists(
        st.one_of(st.floats(-1.0, 100.0), st.sampled_from([0.0, 0.0333, 1e4])), min_size=1, max_size=12
    ),
    seed=st.integers(0, 2**16),
    variant=st.sampled_from(["heedful", "paper"]),
)
def test_the_loop_survives_hostile_modules_and_timestamps(
    outputs: list[object], times: list[float], seed: int, variant: str
) -> None:
    config = Config(
        variant=variant, lambdas={"detector": 0.0}, guard=GuardParams(timeout_s=None, backoff_s=0.0)
    )
    pipe = Pipeline(Scripted(outputs), RandomPose(seed), config)
    for i, t in enumerate(times):
        record = pipe.step(Frame(i, t, IMAGE))
        assert record.index == i
        line = json.dumps(record.to_dict(), allow_nan=False)  # strict JSON: no NaN reached the record
        assert json.loads(line)["index"] == i
        for track in record.tracks:
            assert all(math.isfinite(v) for v in track["xyxy"]) and math.isfinite(track["entropy"])
        for decision in record.decisions.values():
            assert math.isfinite(decision.gain) and math.isfinite(decision.reward), decision
            assert all(math.isfinite(v) for v in decision.terms.values())
            for target in decision.per_target.values():
                assert math.isfinite(target["gain"]) and math.isfinite(target["reward"])
        if record.poses is not None:
            assert np.isfinite(record.poses.xy).all() and np.isfinite(record.poses.confidence).all()
