"""Faults on demand: :class:`FaultInjector` wraps any module and makes a share of its calls fail.

What the module boundary (:mod:`heedful.modules.guard`) does about a fault is only believable if
the fault can be produced at will, on any backend and on the command line
(``heedful run --inject-fault detector:raise:0.2``), not just in unit tests. Kinds:

* ``raise``: the call raises :class:`InjectedFault`;
* ``hang``: the call blocks for ``hang_s`` seconds (or until :meth:`FaultInjector.release`), then
  returns the module's real output;
* ``slow``: the call takes ``slow_ms`` longer (default ten times the module's cost estimate, per
  crop for pose), then returns the real output;
* ``garbage``: the real output, corrupted by one of :data:`GARBAGE` (``any``: a random one per
  call): ``nan`` / ``inf`` (one row; the guard drops it, or rejects a one-row output),
  ``out_of_frame`` (a box reaching past the frame, clipped; keypoints far outside it), ``inverted``
  (a box with x2 < x1, detectors), ``wrong_shape`` (boxes with five columns; one pose more than
  crops), ``wrong_layout`` (keypoints of another layout, pose modules), ``wrong_type`` (not a
  Detections / Poses at all).

Which calls fail: each with probability ``rate`` from a generator seeded with ``seed`` (the same
calls fail on every run), or exactly the call numbers in ``calls`` (1-based). Attribute reads go
to the wrapped module (``cost``, ``layout``, ``backend``...), so the injector stands in for it
anywhere, the live runtime's child processes included (:meth:`spawn_factory`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from heedful.layouts import COCO17, COCO_WHOLEBODY133
from heedful.types import Detections, Frame, Poses

KINDS = ("raise", "hang", "slow", "garbage")
GARBAGE = ("nan", "inf", "out_of_frame", "inverted", "wrong_shape", "wrong_layout", "wrong_type")
_FOR_KIND = {
    "detector": ("nan", "inf", "out_of_frame", "inverted", "wrong_shape", "wrong_type"),
    "pose": ("nan", "inf", "out_of_frame", "wrong_shape", "wrong_layout", "wrong_type"),
}


class InjectedFault(RuntimeError):
    """The fault a ``raise`` injection raises."""


@dataclass(frozen=True)
class FaultSettings:
    """What to inject (see the module docstring); validated on construction."""

    kind: str
    rate: float = 0.1
    seed: int = 0
    garbage: str = "any"
    calls: frozenset[int] | None = None
    hang_s: float = 30.0
    slow_ms: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"fault kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not (isinstance(self.rate, int | float) and 0.0 <= self.rate <= 1.0):
            raise ValueError(f"fault rate must be a number in [0, 1], got {self.rate!r}")
        if self.garbage != "any" and self.garbage not in GARBAGE:
            raise ValueError(f"garbage must be 'any' or one of {', '.join(GARBAGE)}, got {self.garbage!r}")
        if not self.hang_s > 0:
            raise ValueError(f"hang_s must be > 0 s, got {self.hang_s!r}")
        if self.slow_ms is not None and not self.slow_ms > 0:
            raise ValueError(f"slow_ms must be > 0 ms, got {self.slow_ms!r}")


class FaultInjector:
    """``module`` with faults injected into some of its calls (see the module docstring).

    ``count`` counts the calls, ``injected`` the faulty ones, and ``log`` lists ``(call number, kind, garbage variant)``
    for each (the first 10,000). A hung call waits on an event: :meth:`release` ends every hang
    at once (tests call it when done, so no thread outlives them).
    """

    def __init__(
        self,
        module: Any,
        kind: str,
        rate: float = 0.1,
        seed: int = 0,
        *,
        garbage: str = "any",
        calls: Collection[int] | None = None,
        hang_s: float = 30.0,
        slow_ms: float | None = None,
    ) -> None:
        settings = FaultSettings(
            kind, rate, seed, garbage, None if calls is None else frozenset(calls), hang_s, slow_ms
        )
        module_kind = getattr(module, "kind", None)
        if module_kind not in _FOR_KIND:
            raise ValueError(f"FaultInjector wraps a detector or pose module, got {type(module).__name__}")
        if garbage not in ("any", *_FOR_KIND[module_kind]):
            raise ValueError(
                f"garbage {garbage!r} does not apply to a {module_kind}; "
                f"valid: any, {', '.join(_FOR_KIND[module_kind])}"
            )
        self.module = module
        self.settings = settings
        self.count = 0  # calls so far
        self.injected = 0
        self.hanging = 0  # calls blocked in a hang now: a caller that went on without one sees 1
        self.log: list[tuple[int, str, str]] = []
        self._lock = threading.Lock()  # the live runtime calls from a worker thread
        self._release = threading.Event()
        self._rng = np.random.default_rng(seed)

    def __getattr__(self, name: str) -> Any:  # only called for names not found on the injector
        if name == "module":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.module, name)

    def __repr__(self) -> str:
        s = self.settings
        return f"FaultInjector({self.module.backend}, kind={s.kind!r}, rate={s.rate}, seed={s.seed})"

    # -- calls ----------------------------------------------------------------------------------
    def __call__(self, frame: Frame, *args: Any) -> Any:
        s = self.settings
        with self._lock:
            self.count += 1
            number = self.count
            hit = number in s.calls if s.calls is not None else bool(self._rng.random() < s.rate)
            variant = ""
            if hit:
                self.injected += 1
                if s.kind == "garbage":
                    choices = _FOR_KIND[self.module.kind]
                    variant = s.garbage if s.garbage != "any" else str(self._rng.choice(choices))
                if len(self.log) < 10_000:
                    self.log.append((number, s.kind, variant))
        if not hit:
            return self.module(frame, *args)
        if s.kind == "raise":
            raise InjectedFault(f"injected fault: {self.module.name} raised on call {number}")
        if s.kind == "hang":
            with self._lock:
                self.hanging += 1
            try:
                self._release.wait(s.hang_s)
            finally:
                with self._lock:
                    self.hanging -= 1
            return self.module(frame, *args)
        if s.kind == "slow":
            items = len(np.asarray(args[0]).reshape(-1, 4)) if self.module.kind == "pose" and args else 1
            delay = s.slow_ms if s.slow_ms is not None else 10.0 * self.module.cost_ms * max(items, 1)
            time.sleep(delay / 1000.0)
            return self.module(frame, *args)
        return self._garbage(variant, frame, self.module(frame, *args))

    def release(self) -> None:
        """End every hang, now and from now on."""
        self._release.set()

    def spawn_factory(self) -> Callable[[], Any] | None:
        """A twin of the wrapped module in a child process, with the same faults injected."""
        inner = self.module.spawn_factory()
        return None if inner is None else partial(_injected_twin, inner, self.settings)

    # -- garbage --------------------------------------------------------------------------------
    def _garbage(self, variant: str, frame: Frame, out: Any) -> Any:
        if variant == "wrong_type":
            return [] if self.module.kind == "detector" else None
        if self.module.kind == "detector":
            return _bad_detections(variant, out, frame.width, frame.height, self._rng)
        return _bad_poses(variant, out, frame.width, frame.height, self._rng)


def _injected_twin(factory: Callable[[], Any], settings: FaultSettings) -> FaultInjector:  # pragma: no cover
    s = settings
    return FaultInjector(
        factory(),
        s.kind,
        s.rate,
        s.seed,
        garbage=s.garbage,
        calls=s.calls,
        hang_s=s.hang_s,
        slow_ms=s.slow_ms,
    )


def _bad_detections(variant: str, out: Detections, w: int, h: int, rng: np.random.Generator) -> Detections:
    """``out`` corrupted after construction (its own checks are past), as a broken backend would."""
    if not len(out):  # something to corrupt: one plausible box
        box = np.array([[w * 0.25, h * 0.25, w * 0.5, h * 0.75]])
        out = Detections(box, np.array([0.8]), np.array([0]), np.array(["person"], dtype=object))
    bad = Detections(out.xyxy.copy(), out.score.copy(), out.class_id.copy(), out.class_name.copy())
    row = int(rng.integers(len(bad)))
    if variant == "nan":
        bad.xyxy[row, 0] = np.nan
    elif variant == "inf":
        bad.xyxy[row, 2] = np.inf
    elif variant == "out_of_frame":
        bad.xyxy[row] = [-0.5 * w, -0.5 * h, bad.xyxy[row, 2] + 2.0 * w, bad.xyxy[row, 3]]
    elif variant == "inverted":
        x1, x2 = bad.xyxy[row, 0], bad.xyxy[row, 2]
        bad.xyxy[row, 0], bad.xyxy[row, 2] = max(x1, x2) + 1.0, min(x1, x2)
    elif variant == "wrong_shape":
        bad.xyxy = np.concatenate([bad.xyxy, np.ones((len(bad.xyxy), 1))], axis=1)
    return bad


def _bad_poses(variant: str, out: Poses, w: int, h: int, rng: np.random.Generator) -> Poses:
    n = len(out)
    if variant == "wrong_layout":
        other = COCO17 if out.layout.name != COCO17.name else COCO_WHOLEBODY133
        k = other.num_keypoints
        return Poses(np.zeros((n, k, 2)), np.zeros((n, k)), other, out.box, out.track_id)
    bad = Poses(out.xy.copy(), out.confidence.copy(), out.layout, out.box.copy(), out.track_id.copy())
    if variant == "wrong_shape":
        bad.xy = np.concatenate([bad.xy, bad.xy[:1] if n else np.zeros((1, *bad.xy.shape[1:]))])
        return bad
    if not n:
        return bad
    row = int(rng.integers(n))
    if variant == "nan":
        bad.xy[row, 0, 0] = np.nan
    elif variant == "inf":
        bad.confidence[row, 0] = np.inf
    elif variant == "out_of_frame":
        bad.xy[row] += [100.0 * w, 100.0 * h]  # beyond any extrapolation (validate.FAR_FRAMES)
        bad.confidence[row] = np.maximum(bad.confidence[row], 0.5)
    return bad


def parse_fault_spec(text: str) -> tuple[str, dict[str, Any]]:
    """``MODULE:KIND[:RATE[:GARBAGE]]`` (the ``--inject-fault`` flag) -> (module, injector keywords).

    >>> parse_fault_spec("detector:garbage:0.2:nan")
    ('detector', {'kind': 'garbage', 'rate': 0.2, 'garbage': 'nan'})
    """
    parts = text.split(":")
    form = "MODULE:KIND[:RATE[:GARBAGE]], e.g. detector:raise:0.2 or pose:garbage:0.1:nan"
    if not 2 <= len(parts) <= 4:
        raise ValueError(f"--inject-fault {text!r}: expected {form}")
    module, kind = parts[0], parts[1]
    if module not in _FOR_KIND:
        raise ValueError(f"--inject-fault {text!r}: module must be detector or pose, got {module!r}")
    kwargs: dict[str, Any] = {"kind": kind}
    if len(parts) >= 3:
        try:
            kwargs["rate"] = float(parts[2])
        except ValueError:
            raise ValueError(
                f"--inject-fault {text!r}: rate must be a number in [0, 1], got {parts[2]!r}"
            ) from None
    if len(parts) == 4:
        if kind != "garbage":
            raise ValueError(f"--inject-fault {text!r}: only garbage takes a variant ({form})")
        kwargs["garbage"] = parts[3]
    try:
        FaultSettings(**kwargs)
    except ValueError as exc:
        raise ValueError(f"--inject-fault {text!r}: {exc}") from None
    if kwargs.get("garbage", "any") not in ("any", *_FOR_KIND[module]):
        raise ValueError(
            f"--inject-fault {text!r}: garbage {kwargs['garbage']!r} does not apply to the {module}; "
            f"valid: any, {', '.join(_FOR_KIND[module])}"
        )
    return module, kwargs
