"""Relevance (paper III-A.2): each track's probability r in [0, 1] of mattering to the human's task.

A relevance model sees the previous frame's state (tracks and poses) and returns one r per track.
:class:`UniformRelevance` returns 1.0 for every track (the paper's unweighted rewards);
:class:`TaskRelevance` (the default of ``heedful run``) follows Zhang et al., "Relevance for Human Robot
Collaboration": a prior from the task (:mod:`heedful.scene.objectives`), updated in log-odds by scene
evidence (:mod:`heedful.scene.evidence`) with an event-triggered objective change and external updates
(:mod:`heedful.scene.external`). The relevant set is the tracks with r above ``threshold`` (0.2).

The update, per track, with ``l_p = logit(prior)`` and ``d = l - l_p`` the evidence's deviation:

* engagement ``s = clip(sum_i w_i e_i, 0, 1)`` over contact, proximity, gaze, interaction and motion;
* target ``d* = G * s - N * a * (1 - q)``, ``q = max(proximity, gaze)`` the attention paid to it:
  ``G`` the gain of full engagement, ``N`` the neglect an object earns when people are seen (``a = 1``
  with a pose, ``w_box`` with boxes only, 0 without people) and nobody is near it or looks at it;
* ``d_t = d* + (d_{t-1} - d*) * exp(-dt / tau)``, ``tau = tau_rise`` when ``d* > d_{t-1}`` else
  ``tau_fall``: exact for any frame rate, monotone in every term, and with no evidence (all terms and
  ``a`` 0) it decays to 0, i.e. r to the prior;
* ``r = sigmoid(clip(l_p + d, -L, L))``. See docs/relevance.md.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from heedful.scene import evidence as ev
from heedful.scene.external import ExternalRelevance, ExternalValue, JsonlRelevanceReader
from heedful.scene.objectives import Objective, resolve_objective

DEFAULT_THRESHOLD = 0.2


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

    threshold = DEFAULT_THRESHOLD

    def relevance(self, state: SceneState) -> np.ndarray:
        return np.ones(len(state.track_ids))


TERMS = ("contact", "proximity", "gaze", "interaction", "motion")


@dataclass(frozen=True)
class RelevanceParams:
    """Parameters of :class:`TaskRelevance` (defaults and their reasons: docs/relevance.md)."""

    threshold: float = DEFAULT_THRESHOLD
    weights: dict[str, float] = field(
        default_factory=lambda: {
            "contact": 0.4,
            "proximity": 0.3,
            "gaze": 0.15,
            "interaction": 0.1,
            "motion": 0.05,
        }
    )
    gain: float = 3.0  # G, log-odds of full engagement: an EXCLUDED (0.01) prior stays < 0.2
    neglect: float = 1.0  # N, log-odds lost when people are seen and ignore the object
    tau_rise_s: float = 0.3
    tau_fall_s: float = 2.0
    limit: float = 6.9  # L, |l| <= L, r in [0.001, 0.999] away from the people's fixed 1.0
    d0: float = 0.15  # proximity length, as a fraction of the person's size
    box_weight: float = 0.5  # w_box: proximity (and availability) from a person's box without hands
    contact_grow: float = 0.1
    min_conf: float = ev.HAND_MIN_CONF
    gaze_power: float = 4.0
    interaction_t0_s: float = 2.0
    interaction_leak_s: float = 5.0
    people_fixed: bool = True  # people keep their prior (1.0) instead of following the evidence
    person_class: str = "person"

    def __post_init__(self) -> None:
        if not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"RelevanceParams.threshold must be in [0, 1], got {self.threshold!r}")
        unknown = set(self.weights) - set(TERMS)
        if unknown or any(w < 0 for w in self.weights.values()):
            raise ValueError(f"RelevanceParams.weights: terms {TERMS}, each >= 0; got {self.weights!r}")
        for name in (
            "gain",
            "tau_rise_s",
            "tau_fall_s",
            "limit",
            "d0",
            "interaction_t0_s",
            "interaction_leak_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"RelevanceParams.{name} must be > 0, got {getattr(self, name)!r}")


def logit(p: Any) -> np.ndarray:
    p = np.clip(np.asarray(p, float), 1e-6, 1 - 1e-6)
    return np.log(p) - np.log1p(-p)


def sigmoid(x: Any) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, float)))


def engagement(terms: dict[str, np.ndarray], weights: dict[str, float]) -> np.ndarray:
    """``s = clip(sum_i w_i e_i, 0, 1)``."""
    total = sum(weights.get(k, 0.0) * np.asarray(v, float) for k, v in terms.items())
    return np.clip(np.asarray(total, float), 0.0, 1.0)


def target_deviation(s: Any, attention: Any, availability: Any, gain: float, neglect: float) -> np.ndarray:
    """``d* = G * s - N * a * (1 - q)``: increasing in ``s`` and ``q``, 0 without evidence (``s = a = 0``)."""
    s, q, a = np.asarray(s, float), np.asarray(attention, float), np.asarray(availability, float)
    return gain * s - neglect * a * (1.0 - np.clip(q, 0.0, 1.0))


def update_deviation(d: Any, target: Any, dt: float, tau_rise: float, tau_fall: float) -> np.ndarray:
    """``d* + (d - d*) * exp(-dt / tau)``, ``tau_rise`` toward a higher target, ``tau_fall`` otherwise."""
    d, target = np.asarray(d, float), np.asarray(target, float)
    tau = np.where(target > d, tau_rise, tau_fall)
    return target + (d - target) * np.exp(-max(float(dt), 0.0) / tau)


def posterior(prior: Any, d: Any, limit: float) -> np.ndarray:
    """``sigmoid(clip(logit(prior) + d, -L, L))``."""
    return sigmoid(np.clip(logit(prior) + np.asarray(d, float), -limit, limit))


@dataclass
class _Track:
    class_name: str
    d: float = 0.0  # log-odds deviation from the prior
    contact_s: float = 0.0  # accumulated contact time T


class TaskRelevance:
    """Relevance from the task's priors and the scene's evidence; see the module docstring."""

    def __init__(
        self,
        objective: Objective | str | None = "generic",
        params: RelevanceParams | None = None,
        external: ExternalRelevance | None = None,
    ) -> None:
        self.params = params or RelevanceParams()
        self._objective = resolve_objective(objective)
        self.external = external
        self.events: list[dict[str, Any]] = []
        self.last: dict[int, float] = {}  # latest relevance per track id
        self._evidence: tuple[list[int], dict[str, np.ndarray]] = ([], {})
        self._tracks: dict[int, _Track] = {}
        self._ext: tuple[dict[int, ExternalValue], dict[str, ExternalValue]] = ({}, {})
        self._t: float | None = None
        self._lock = threading.Lock()

    @property
    def threshold(self) -> float:
        return self.params.threshold

    @property
    def objective(self) -> Objective:
        return self._objective

    def set_objective(self, objective: Objective | str, t: float | None = None) -> None:
        """Change the task: an event that re-evaluates every track's relevance with the new priors
        (the evidence gathered so far is kept). Safe to call from another thread."""
        new = resolve_objective(objective)
        with self._lock:
            old, self._objective = self._objective, new
            self.events.append(
                {"t": self._t if t is None else t, "event": "objective", "from": old.name, "to": new.name}
            )
            for tid, tr in self._tracks.items():
                prior, fixed = self._prior(tid, tr.class_name)
                self.last[tid] = fixed if fixed is not None else self._output(tr, prior)

    def relevant_ids(self) -> list[int]:
        """The relevant set after the latest frame: track ids with r above the threshold."""
        return sorted(tid for tid, r in self.last.items() if r > self.threshold)

    def _prior(self, tid: int, class_name: str) -> tuple[float, float | None]:
        """(prior, fixed output or None): the objective's prior, replaced by external class then track values."""
        prior = self._objective.prior(class_name, self.params.person_class)
        fixed = None
        for value in (self._ext[1].get(class_name), self._ext[0].get(tid)):
            if value is not None and value.relevance is not None:
                prior, fixed = (prior, value.relevance) if value.fixed else (value.relevance, None)
        return prior, fixed

    def _output(self, tr: _Track, prior: float) -> float:
        if tr.class_name == self.params.person_class and self.params.people_fixed:
            return prior
        return float(posterior(prior, tr.d, self.params.limit))

    def relevance(self, state: SceneState) -> np.ndarray:
        p = self.params
        spec = self.external.poll_objective(float(state.t)) if self.external is not None else None
        if spec is not None:  # an external objective change: applied before this frame's update
            try:
                self.set_objective(spec, float(state.t))
            except (ValueError, ImportError) as exc:
                self.events.append(
                    {
                        "t": float(state.t),
                        "event": "objective-error",
                        "to": spec.name,
                        "error": str(exc)[:300],
                    }
                )
        with self._lock:
            dt = 0.0 if self._t is None else max(float(state.t) - self._t, 0.0)
            self._t = float(state.t)
            if self.external is not None:
                self._ext = self.external.poll(self._t)
            terms, availability = ev.scene_evidence(state, p)
            ids = [int(i) for i in state.track_ids]
            tracks = [self._tracks.get(tid) or _Track(str(c)) for tid, c in zip(ids, state.class_name)]
            total = ev.accumulate_contact(
                np.array([tr.contact_s for tr in tracks]), terms["contact"], dt, p.interaction_leak_s
            )
            terms["interaction"] = ev.interaction(total, p.interaction_t0_s)
            s = engagement(terms, p.weights)
            attention = np.maximum(terms["proximity"], terms["gaze"])
            target = target_deviation(s, attention, availability, p.gain, p.neglect)
            d = update_deviation([tr.d for tr in tracks], target, dt, p.tau_rise_s, p.tau_fall_s)
            names = [str(c) for c in state.class_name]
            for tr, name, d_i, t_i in zip(tracks, names, d.tolist(), total.tolist()):
                tr.class_name, tr.d, tr.contact_s = name, d_i, t_i
            self._tracks = dict(zip(ids, tracks))
            pf = [self._prior(tid, name) for tid, name in zip(ids, names)]
            prior = np.array([a for a, _ in pf], float)
            fixed = np.array([np.nan if b is None else b for _, b in pf], float)
            out = posterior(prior, d, p.limit)
            if p.people_fixed:
                out = np.where(np.array(names, dtype=object) == p.person_class, prior, out)
            out = np.where(np.isnan(fixed), out, fixed)
            self.last = dict(zip(ids, out.tolist()))
            self._evidence = (ids, terms | {"engagement": s})
            return out

    @property
    def last_evidence(self) -> dict[int, dict[str, float]]:
        """Every evidence term (and the engagement s) of each track on the latest frame."""
        ids, terms = self._evidence
        rounded = {k: np.round(v, 4).tolist() for k, v in terms.items()}
        return {tid: {k: v[i] for k, v in rounded.items()} for i, tid in enumerate(ids)}


def build_task_relevance(
    objective: Objective | str | None = "generic",
    relevance_in: str | None = None,
    params: RelevanceParams | None = None,
    objectives_dir: str | None = None,
) -> tuple[TaskRelevance, JsonlRelevanceReader | None]:
    """The model of ``heedful run``: ``objective`` (name, file or text) and, with ``relevance_in``, a
    JSON-lines file of external updates tailed on a background thread (read once before the first
    frame; call the reader's ``stop()`` when done); the feed may name objective files only inside
    ``objectives_dir``."""
    store = ExternalRelevance(objectives_dir) if relevance_in else None
    model = TaskRelevance(objective, params, store)
    if store is None or relevance_in is None:
        return model, None
    reader = JsonlRelevanceReader(relevance_in, store)
    reader.read_available()
    return model, reader.start()
