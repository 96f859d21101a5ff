"""Typed configuration of the scheduling loop, validated on construction.

Every parameter of the method lives in one frozen dataclass here (or in the scene/tracking
parameter classes it nests). :func:`config_from_dict` builds a :class:`Config` from plain data
(YAML or TOML, see docs/config.md) and names the bad field, its value and the valid range.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from heedful.modules.guard import GuardParams
from heedful.scene.regions import SceneParams
from heedful.tracking.flow import FlowParams
from heedful.tracking.kalman import KalmanParams
from heedful.tracking.tracker import TrackerParams


class ConfigError(ValueError):
    """A configuration value is wrong; the message names the field, the value and the valid range."""


def _positive(obj: Any, *names: str, allow_zero: bool = False) -> None:
    for name in names:
        value = getattr(obj, name)
        ok = (
            isinstance(value, int | float)
            and np.isfinite(value)
            and (value >= 0 if allow_zero else value > 0)
        )
        if not ok:
            bound = ">= 0" if allow_zero else "> 0"
            raise ConfigError(
                f"{type(obj).__name__}.{name} must be a finite number {bound}, got {_short(value)}"
            )


@dataclass(frozen=True)
class MotionNoise:
    """Process-noise scale of a track whose patch is moving / stationary (docs/motion-noise.md)."""

    moving_scale: float = 2.0
    still_scale: float = 0.02
    still_velocity_tau_s: float = 0.3  # a stationary patch's velocity decays with this time constant
    max_change_gain: float = 10.0  # cap on CR / epsilon in a moving patch's noise scale

    def __post_init__(self) -> None:
        _positive(self, "moving_scale", "still_scale", "still_velocity_tau_s", "max_change_gain")

    def scales(
        self, moving: np.ndarray, dt: float, change_ratio: np.ndarray | None = None, epsilon: float = 0.05
    ) -> tuple[np.ndarray, np.ndarray]:
        """Process-noise scale and velocity damping of tracks with these motion statuses: a moving
        patch's noise is ``moving_scale`` times how far its change ratio exceeds epsilon (at most
        ``max_change_gain`` times), so a patch that changes a lot grows uncertain faster."""
        moving = np.asarray(moving, dtype=bool)
        gain: float | np.ndarray = 1.0
        if change_ratio is not None and epsilon > 0:
            gain = np.minimum(
                np.maximum(np.asarray(change_ratio, float) / epsilon, 1.0), self.max_change_gain
            )
        noise = np.where(moving, self.moving_scale * gain, self.still_scale)
        damping = np.where(moving, 1.0, math.exp(-dt / self.still_velocity_tau_s))
        return noise, damping


DETECTOR_VALUES = ("accuracy", "information")
POSE_VALUES = ("accuracy", "information")
DRIFT_CLOCKS = ("time", "change")


@dataclass(frozen=True)
class DetectionRewardParams:
    """heedful's scene-discovery term (docs/rewards.md)."""

    discovery_rate_hz: float = 0.2  # prior rate at which unseen objects enter, per second
    change_rate_hz: float = 10.0  # arrival rate when the background changes by reference_cr or more
    reference_cr: float = 0.02  # background change ratio taken as "something is moving out there"
    typical_box_fraction: float = 0.25  # size of a newly found box, as a fraction of the frame
    new_object_relevance: float = 1.0  # relevance prior of an object not yet seen
    # heedful: the detector runs at least this often (s) while a track exists (None: no limit)
    max_age_s: float | None = 2.0
    # heedful: scale each track's predicted box variance by the drift learned from the detector's
    # residuals (rewards/learned.py). Off by default: measured on the development split, it
    # lowered box AP (docs/rewards.md, "Learned online")
    learn_drift: bool = False
    # heedful: what a detector run is worth: "accuracy", the object-frames of box-AP credit it
    # restores (rewards/accuracy.py), or "information", the nats it teaches (mutual information)
    value: str = "accuracy"
    # heedful, valued in accuracy: the IoU thresholds a held box is credited at, from the lowest
    # to the highest in steps of 0.05 (COCO's 0.50-0.95; 0.5 and 0.5 for a tracking user's MOTA)
    credit_iou_min: float = 0.5
    credit_iou_max: float = 0.95

    def __post_init__(self) -> None:
        if self.value not in DETECTOR_VALUES:
            raise ConfigError(
                f"DetectionRewardParams.value must be one of {DETECTOR_VALUES}, got {self.value!r}"
            )
        if not 0 < self.credit_iou_min <= self.credit_iou_max <= 1:
            raise ConfigError(
                "DetectionRewardParams needs 0 < credit_iou_min <= credit_iou_max <= 1, got "
                f"{self.credit_iou_min!r}, {self.credit_iou_max!r}"
            )
        _positive(self, "discovery_rate_hz", "change_rate_hz", allow_zero=True)
        _positive(self, "typical_box_fraction", "reference_cr")
        if self.max_age_s is not None:
            _positive(self, "max_age_s")
        if not 0 <= self.new_object_relevance <= 1:
            raise ConfigError(
                f"DetectionRewardParams.new_object_relevance must be in [0, 1], got {self.new_object_relevance!r}"
            )


@dataclass(frozen=True)
class PoseRewardParams:
    """Pose uncertainty model (paper IV-B and heedful's held-estimate extension)."""

    confidence_eps: float = 1e-3  # clamp of the extrapolated confidence to [eps, 1 - eps]
    prior_confidence: float = 0.5  # assumed confidence of a person never posed
    sigma_floor_px: float = 1.0  # heedful: no keypoint is located better than this (px)
    sigma_floor_fraction: float = 0.5  # heedful: ... nor better than this fraction of sigma_base
    extrapolation_horizon_s: float = 0.5  # heedful: confidences extrapolated at most this far
    max_age_s: float | None = 1.0  # heedful: re-pose a person whose pose is older (None: never)
    # heedful: a pose run holds at most the crops that fit in this many frame periods (at least
    # one), so that it never holds the device (and the detector queued behind it) for long; the
    # people with the most to gain go first (docs/rewards.md, "One run at a time"). None: no cap
    max_run_frames: float | None = 1.0
    drift_moving: float = 0.25  # heedful: articulation drift, fraction of person scale per sqrt(s)
    drift_still: float = 0.05
    # heedful: what the articulation drift is integrated over since a person's run: "change" (the
    # still drift over the seconds since, plus the moving drift's excess over the seconds of
    # typical movement the person's patch showed: rewards/learned.py, ChangeClock; docs/rewards.md,
    # the default since 2026-12-25), or "time" (the drift of the person's motion status now, times
    # the seconds since)
    drift_clock: str = "change"
    # heedful: a detection that corrects a track's box moves its carried pose only by the share the
    # box's error since the run explains (tracking/pose_memory.py: PoseMemory.reanchor)
    reanchor: bool = True
    # heedful: a pose run on people posed before waits a frame when the detector was started on
    # this frame and is expected back before the next, so that its crops are cut from the boxes the
    # detection corrects (policy.py: _fresh_boxes_next; docs/rewards.md)
    after_detection: bool = False
    # heedful: scale the drift by what the whole-body pose's own runs show (rewards/learned.py,
    # KeypointDriftScale); the body, hands and face stages always learn theirs
    learn_drift: bool = False
    # heedful: mean square of a keypoint's carry error per px^2 of box-size change since the run
    # (a box that grew by extent, not by scale: a person entering or turning); 1/3 = E[u^2], u ~ U(0, 1)
    reshape_var: float = 1.0 / 3.0
    person_class: str = "person"
    # heedful: what a pose run is worth: "accuracy", the person-frames of keypoint-AP (OKS) credit
    # it restores (rewards/accuracy.py), or "information", the nats it teaches (the held entropy)
    value: str = "accuracy"

    def __post_init__(self) -> None:
        if self.value not in POSE_VALUES:
            raise ConfigError(f"PoseRewardParams.value must be one of {POSE_VALUES}, got {self.value!r}")
        if self.drift_clock not in DRIFT_CLOCKS:
            raise ConfigError(
                f"PoseRewardParams.drift_clock must be one of {DRIFT_CLOCKS}, got {_short(self.drift_clock)}"
            )
        if not 0 < self.confidence_eps < 0.5:
            raise ConfigError(
                f"PoseRewardParams.confidence_eps must be in (0, 0.5), got {self.confidence_eps!r}"
            )
        if not 0 < self.prior_confidence < 1:
            raise ConfigError(
                f"PoseRewardParams.prior_confidence must be in (0, 1), got {self.prior_confidence!r}"
            )
        _positive(
            self,
            "sigma_floor_px",
            "sigma_floor_fraction",
            "drift_moving",
            "drift_still",
            "reshape_var",
            allow_zero=True,
        )
        _positive(self, "extrapolation_horizon_s")
        if self.max_age_s is not None:
            _positive(self, "max_age_s")
        if self.max_run_frames is not None:
            _positive(self, "max_run_frames")


BUDGET_SPENDS = ("all", "up-to")  # BudgetSpec.spend


@dataclass(frozen=True)
class BudgetSpec:
    """A compute target for one module: ``ms_per_s`` of module time per second of video, or
    ``share``, the fraction of what running on every frame would cost. ``spend``: ``"up-to"``, the
    default (a ceiling: the price never falls below the base price, so a scene that needs less
    than the budget is scheduled as without one), or ``"all"`` (the budget is spent, on the oldest
    estimates when the scene's value would spend less: the price may fall below the base price;
    docs/budget.md "Up to the budget")."""

    ms_per_s: float | None = None
    share: float | None = None
    spend: str = "up-to"  # docs/budget.md "Up to the budget": measured better than "all"

    def __post_init__(self) -> None:
        if (self.ms_per_s is None) == (self.share is None):
            raise ConfigError("BudgetSpec needs exactly one of ms_per_s or share")
        for name in ("ms_per_s", "share"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
                raise ConfigError(f"BudgetSpec.{name} must be a number, got {_short(value)}")
        if self.ms_per_s is not None and not 0 < self.ms_per_s < float("inf"):
            raise ConfigError(f"BudgetSpec.ms_per_s must be a finite number > 0, got {self.ms_per_s!r}")
        if self.share is not None and not 0 < self.share <= 1:
            raise ConfigError(f"BudgetSpec.share must be in (0, 1], got {self.share!r}")
        if self.spend not in BUDGET_SPENDS:
            raise ConfigError(
                f"BudgetSpec.spend must be one of {', '.join(BUDGET_SPENDS)}, got {_short(self.spend)}"
            )


# the floor of several streams on one device (Config.max_overdue, docs/scale.md): past 4 times its
# maximum age a module runs whatever the price of device time (the detector at least every 8 s
# while a stream has a track, a pose every 4 s); a stated operating point, not fitted
STREAM_MAX_OVERDUE = 4.0

VARIANTS = ("heedful", "paper")
# default worth per module and unit (docs/rewards.md): nats for the information gains (per
# keypoint for pose), object-frames of box-AP credit for the detector valued in accuracy; pose
# valued in accuracy has none: its person-frames of keypoint-AP credit are priced per ms of device
# time as the detector's object-frames are (one price on device time)
DEFAULT_WORTH = {"detector-information": 4.0, "detector-accuracy": 0.5, "pose-information": 2.0}
# a module's own compute, or the device all modules share (``share``: of the device's time)
BUDGETS = ("detector", "pose", "device")
MODULES = ("detector", "pose")  # the modules a lambda or a worth is for
POSE_MODES = ("person", "frame")
CREDIT_SHARES = ("target", "metric")


@dataclass(frozen=True)
class Config:
    """Everything the scheduling loop needs besides the modules themselves."""

    variant: str = "heedful"
    pose_mode: str = "person"
    lambdas: dict[str, float] = field(default_factory=dict)  # value per ms; unset: from ``worth``
    # what a run must be worth, per module (unset: :data:`DEFAULT_WORTH`): nats (per keypoint for
    # pose), or valued in accuracy, object-frames of box-AP credit (detector) and person-frames of
    # keypoint-AP credit (pose, per person's run; unset: the detector's price per ms)
    worth: dict[str, float] = field(default_factory=dict)
    budget: dict[str, BudgetSpec] = field(default_factory=dict)
    scene: SceneParams = field(default_factory=SceneParams)
    tracker: TrackerParams = field(default_factory=TrackerParams)
    # boxes carried by optical flow between detector runs (tracking/flow.py; off in the paper's
    # variant, whose tracker only predicts)
    flow: FlowParams = field(default_factory=FlowParams)
    motion: MotionNoise = field(default_factory=MotionNoise)
    detection: DetectionRewardParams = field(default_factory=DetectionRewardParams)
    pose: PoseRewardParams = field(default_factory=PoseRewardParams)
    guard: GuardParams = field(default_factory=GuardParams)  # module faults (docs/reliability.md)
    # heedful, modules valued in accuracy: what one target-frame of credit counts for: "target",
    # one (an object or person held for a frame), or "metric", its share of one frame of its
    # axis' AP (1 / (targets of its class x classes) for boxes, 1 / people for poses)
    credit_share: str = "metric"
    # under a device budget the age triggers are priced; a module (each person's, for pose) whose
    # age passes ``max_overdue`` times its maximum age runs whatever the price: the floor no
    # stream of several on one device falls below (docs/scale.md). None: priced at every age
    max_overdue: float | None = None
    # heedful: a fixed price on device time, the multiplier on every module's lambda that a device
    # budget's controller sets when there is one (docs/budget.md, "A fixed price"): above 1 every
    # run must buy more, below 1 less, and the age triggers are priced by it as under a budget (a
    # stale module runs once its age passes the price times its maximum age), so that one number
    # moves the whole schedule's compute; 1, the default, keeps the age triggers hard
    device_price: float = 1.0
    # heedful: the price per ms of device time of a keypoint stage valued in accuracy (the whole
    # body or a part) with no worth of its own, as a share of the detector's price per ms: a
    # person-frame of keypoint-AP credit is bought at this rate against an object-frame of box-AP
    # credit. 1 by default: 1/3 buys more pose AP but not more against the baselines' envelope
    # (docs/operating_point.md, docs/rewards.md "A cheaper pose")
    keypoint_price: float = 1.0

    def __post_init__(self) -> None:
        for name in ("device_price", "keypoint_price"):
            price = getattr(self, name)
            if not (isinstance(price, int | float) and np.isfinite(price) and price > 0):
                raise ConfigError(f"Config.{name} must be a finite number > 0, got {_short(price)}")
        price = self.device_price
        if price != 1.0 and "device" in self.budget:
            raise ConfigError(
                "Config.device_price and Config.budget.device are both set: a device budget sets the "
                "price of device time itself; drop one of them"
            )
        if self.max_overdue is not None and not (
            isinstance(self.max_overdue, int | float) and 1 <= self.max_overdue < float("inf")
        ):
            raise ConfigError(
                f"Config.max_overdue must be a number >= 1 (or None), got {_short(self.max_overdue)}"
            )
        if self.variant not in VARIANTS:
            raise ConfigError(f"Config.variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.pose_mode not in POSE_MODES:
            raise ConfigError(f"Config.pose_mode must be one of {POSE_MODES}, got {self.pose_mode!r}")
        if self.credit_share not in CREDIT_SHARES:
            raise ConfigError(
                f"Config.credit_share must be one of {CREDIT_SHARES}, got {self.credit_share!r}"
            )
        for table in ("lambdas", "worth"):
            unknown = sorted(set(getattr(self, table)) - set(MODULES))
            if unknown:  # the parts and the modules installed under the entry points are known too
                from heedful.stages.plugins import known_modules

                known = known_modules()
                unknown = [name for name in unknown if name not in known]
            if unknown:
                raise ConfigError(
                    f"Config.{table}: unknown module {unknown[0]!r}; modules: {', '.join(known)}"
                )
        for name, lam in self.lambdas.items():
            if not (isinstance(lam, int | float) and np.isfinite(lam) and lam >= 0):
                raise ConfigError(
                    f"Config.lambdas.{name} must be a finite number >= 0 (nats per ms), got {_short(lam)}"
                )
        for name, value in self.worth.items():
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise ConfigError(f"Config.worth.{name} must be a finite number > 0, got {_short(value)}")
        for name, spec in self.budget.items():
            if name not in BUDGETS:
                raise ConfigError(
                    f"Config.budget.{name}: no such budget (budgets are for {', '.join(BUDGETS)})"
                )
            if not isinstance(spec, BudgetSpec):
                raise ConfigError(f"Config.budget.{name} must be a BudgetSpec, got {_short(spec)}")

    @property
    def horizon_s(self) -> float | None:
        """How far confidences are extrapolated: bounded in heedful's variant, not in the paper's."""
        return self.pose.extrapolation_horizon_s if self.variant == "heedful" else None

    def lam(
        self,
        module: str,
        nominal_cost_ms: float,
        keypoints: float = 1,
        detector_ms: float | None = None,
        keypoint_stage: bool = False,
    ) -> float:
        """lambda_j: the configured one, else worth_j (per keypoint for pose valued in information)
        over the nominal cost; pose valued in accuracy, and any declared stage (docs/extending.md),
        with no worth of its own is priced per ms as the detector's worth is (over its nominal
        cost ``detector_ms``): one price per ms of device time (a configured ``lambdas.detector``
        prices the detector alone), times ``keypoint_price`` for a ``keypoint_stage`` in heedful's
        variant."""
        if module in self.lambdas:
            return float(self.lambdas[module])
        worth = self.worth_of(module)
        if worth is None:  # priced as the detector's worth per ms of device time
            if detector_ms is None:
                raise ValueError(
                    f"{module} without a worth of its own is priced per ms as the detector: needs detector_ms"
                )
            detector = self.worth_of("detector")
            assert detector is not None  # the detector always has a worth
            rate = self.keypoint_price if keypoint_stage and self.variant == "heedful" else 1.0
            return float(rate * detector / max(detector_ms, 1e-6))
        if module == "pose" and self.pose_value == "information":
            worth *= keypoints
        return float(worth / max(nominal_cost_ms, 1e-6))

    @property
    def scene_params(self) -> SceneParams:
        """The scene analysis's parameters: ``scene``, with camera-motion compensation off in the
        paper's variant (its Eq. 1-3 difference consecutive frames as they are)."""
        if self.variant == "paper" and self.scene.camera_motion:
            return dataclasses.replace(self.scene, camera_motion=False)
        return self.scene

    @property
    def carried_by_flow(self) -> bool:
        """Whether tracks are carried by optical flow between detector runs: ``flow.enabled`` in
        heedful's variant; never in the paper's (its skipped frames are predicted only)."""
        return self.variant != "paper" and self.flow.enabled

    @property
    def detector_value(self) -> str:
        """The unit of the detector's gain: "accuracy" (heedful's default) or "information"
        (the paper's variant always, heedful's with ``detection.value = "information"``)."""
        return "information" if self.variant == "paper" else self.detection.value

    @property
    def pose_value(self) -> str:
        """The unit of the pose gain: "accuracy" (heedful's default: person-frames of keypoint-AP
        credit) or "information" (nats: the paper's variant always, heedful's with
        ``pose.value = "information"``)."""
        return "information" if self.variant == "paper" else self.pose.value

    def worth_of(self, module: str) -> float | None:
        """worth_j: the configured one, else the default for the unit of module j's gain (None for
        pose valued in accuracy: priced per ms as the detector, :meth:`lam`)."""
        if module in self.worth:
            return float(self.worth[module])
        if module == "detector":
            return DEFAULT_WORTH["detector-" + self.detector_value]
        if module == "pose":
            return None if self.pose_value == "accuracy" else DEFAULT_WORTH["pose-information"]
        return None  # a declared stage: priced per ms of device time as the detector

    def replace(self, **changes: Any) -> Config:
        return dataclasses.replace(self, **changes)


def _build(cls: type, data: Any, path: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'config'} must be a table of fields, got {_short(data)}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"unknown field {path + '.' if path else ''}{unknown[0]}; valid fields: {sorted(names)}"
        )
    kwargs = {key: _value(hints[key], value, f"{path}.{key}" if path else key) for key, value in data.items()}
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:  # ConfigError included: say where in the file it was
        raise ConfigError(f"{path}: {exc}" if path else str(exc)) from exc


def _value(hint: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, path)  # type: ignore[arg-type]
    if origin is dict:
        _, value_hint = typing.get_args(hint)
        if not isinstance(value, dict):
            raise ConfigError(f"{path} must be a table, got {_short(value)}")
        return {str(k): _value(value_hint, v, f"{path}.{k}") for k, v in value.items()}
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{path} must be a number, got {_short(value)}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path} must be an integer, got {_short(value)}")
        return value
    if hint is bool and not isinstance(value, bool):
        raise ConfigError(f"{path} must be true or false, got {_short(value)}")
    if hint is str and not isinstance(value, str):
        raise ConfigError(f"{path} must be a string, got {_short(value)}")
    return value


def _short(value: Any) -> str:
    """A value's repr for an error message, cut short (a config may hold anything)."""
    import reprlib

    r = reprlib.Repr()
    r.maxstring, r.maxother, r.maxlist, r.maxdict, r.maxlevel = 60, 60, 6, 6, 3
    return r.repr(value)


def config_from_dict(data: dict[str, Any]) -> Config:
    """Build and validate a :class:`Config` from nested plain data."""
    return _build(Config, data, "")


def config_from_data(data: dict[str, Any]) -> Config:
    """A :class:`Config` from a config file's data (:func:`load_config_file`), budgets included:
    ``budget: {device: {share: 0.5}}`` and the like (docs/config.md)."""
    data = dict(data)
    budget = data.pop("budget", None)
    config = config_from_dict(data)
    if budget:
        if not isinstance(budget, dict):
            raise ConfigError(f"budget must be a table of budgets by module, got {_short(budget)}")
        specs = {}
        for name, spec in budget.items():
            if not isinstance(spec, dict):
                raise ConfigError(f"budget.{name} must be a table with ms_per_s or share, got {_short(spec)}")
            unknown = sorted(set(spec) - {"ms_per_s", "share", "spend"})
            if unknown:
                raise ConfigError(
                    f"budget.{name}: unknown field {unknown[0]!r}; valid fields: ms_per_s, share, spend"
                )
            try:
                specs[name] = BudgetSpec(**spec)
            except TypeError as exc:
                raise ConfigError(f"budget.{name}: {exc}") from None
        config = config.replace(budget=specs)
    return config


MAX_CONFIG_BYTES = 256 * 1024  # a configuration is a few kB; anything far larger is refused


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Read a YAML (.yaml/.yml) or TOML (.toml) file into plain data. Refused with a
    :class:`ConfigError` naming the problem: a missing file, one over :data:`MAX_CONFIG_BYTES`, not
    UTF-8, a syntax error (with its line), YAML tags or anchors/aliases (a config needs neither; an
    alias bomb expands exponentially), anything but a table at the top."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    size = path.stat().st_size
    if size > MAX_CONFIG_BYTES:
        raise ConfigError(
            f"config file {path} is {size} bytes; a configuration is at most {MAX_CONFIG_BYTES}"
        )
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"config file {path} is not UTF-8 text (byte {exc.start}): save it as UTF-8"
        ) from None
    if path.suffix in (".yaml", ".yml"):
        data = _load_yaml(text, path)
    elif path.suffix == ".toml":
        import tomllib

        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
    else:
        raise ConfigError(f"config file {path} must end in .yaml, .yml or .toml")
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a table of fields at the top level")
    return data


def _load_yaml(text: str, path: Path) -> Any:
    import yaml

    try:
        for event in yaml.parse(text, Loader=yaml.SafeLoader):
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None):
                raise ConfigError(
                    f"config file {path} uses YAML anchors or aliases (&, *): write the values out"
                )
            implicit = getattr(
                event, "implicit", True
            )  # a (plain, quoted) pair on scalars, a bool on collections
            explicit = not (implicit[0] if isinstance(implicit, tuple) else implicit)
            if getattr(event, "tag", None) not in (None, "!") and explicit:
                raise ConfigError(f"config file {path} uses a YAML tag ({event.tag}): plain values only")
        data = yaml.safe_load(text)
        return {} if data is None else data  # an empty file; [] or a scalar is refused by the caller
    except yaml.YAMLError as exc:
        where = getattr(exc, "problem_mark", None)
        line = f" (line {where.line + 1}, column {where.column + 1})" if where is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"config file {path} is not valid YAML{line}: {problem}") from None


__all__ = [
    "BudgetSpec",
    "Config",
    "ConfigError",
    "DetectionRewardParams",
    "FlowParams",
    "GuardParams",
    "KalmanParams",
    "MotionNoise",
    "PoseRewardParams",
    "SceneParams",
    "TrackerParams",
    "config_from_data",
    "config_from_dict",
    "load_config_file",
]
