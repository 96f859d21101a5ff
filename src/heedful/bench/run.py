"""``heedful bench``: trace each clip once, replay every policy on the simulated clock, score it.

For each clip: the trace (cached by clip content and settings) is the offline ``always``
reference; every policy runs through the same :class:`~heedful.pipeline.Pipeline` with
trace-backed modules on a :class:`~heedful.runtime.replay.StreamSimulator`; its frames are scored
by ``bench.metrics`` against the frames that need each module (``bench.needs``). Knob sweeps
(worth for heedful, N for interval, the threshold for diff) give the accuracy-compute curves.

Relevance: ``heedful`` and its variants weight their gains by a
:class:`~heedful.scene.relevance.TaskRelevance` of the bench's objective (a fresh model per replay);
``heedful-uniform`` is the same policy with r = 1 for every track; the baselines decide without it.
The reference relevant set (``stream_box_iou_relevant``) is the objective's relevance over the
``always`` trace (:func:`~heedful.scene.trace_relevance.relevance_over_trace`), one for every policy.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats as scipy_stats

from heedful.bench.costs import DEFAULT_PROFILE, CostProfile
from heedful.bench.crop_poses import CropPoseCache, ModelPose
from heedful.bench.frontier import AXES as FRONTIER_AXES
from heedful.bench.metrics import evaluate, relevant_references
from heedful.bench.mot import MotSequence, check_length
from heedful.bench.needs import NeedParams, Needs, compute_needs
from heedful.bench.oracle import Schedule, SchedulePolicy, oracle_frontier
from heedful.bench.policies import make_policy
from heedful.bench.pool import Runner
from heedful.bench.scoring import stream_scores
from heedful.bench.streams import write_streams
from heedful.bench.trace import Trace
from heedful.bench.trace_modules import TraceDetector, TracePose
from heedful.config import BudgetSpec, Config
from heedful.io.sources import open_source
from heedful.modules.base import PoseModule
from heedful.pipeline import Pipeline
from heedful.policy import Policy
from heedful.runtime.replay import SimFrame, StreamSimulator
from heedful.scene.objectives import Objective, resolve_objective
from heedful.scene.relevance import RelevanceModel, TaskRelevance, UniformRelevance
from heedful.scene.trace_relevance import relevance_over_trace
from heedful.timebase import HOLD_FRAME, check_hold
from heedful.tracking.tracker import Tracker
from heedful.types import Frame

POLICIES = (
    "heedful",
    "heedful-uniform",
    "heedful-paper",
    "heedful-frame",
    "parallel",
    "oracle",
    "always",
    "interval-3",
    "diff-0.02",
    "detect-when-lost",
)
SWEEPS: dict[str, list[str]] = {
    # the detector's worth in object-frames of box-AP credit (the default 0.5), as a fixed price
    # on device time for every module (Config.device_price: W / 0.5)
    "heedful": [f"heedful@{w:g}" for w in (0.25, 0.5, 1.0, 2.0, 4.0)],
    "heedful-uniform": [f"heedful-uniform@{w:g}" for w in (0.25, 0.5, 1.0, 2.0, 4.0)],
    "heedful-budget": [f"heedful-budget-{p}" for p in (25, 50, 75)],
    "interval": [f"interval-{n}" for n in (1, 2, 3, 5, 10, 20)],
    "diff": [f"diff-{x:g}" for x in (0.005, 0.01, 0.02, 0.05, 0.1, 0.2)],
    "detect-when-lost": [
        "detect-when-lost",
        "detect-when-lost-n2",
        "detect-when-lost-n4",
        "detect-when-lost-n8",
        "detect-when-lost-n4-t0.3",
        "detect-when-lost-n4-t0.7",
    ],
}


def frames_of(trace: Trace) -> Iterator[Frame]:
    """Decode the traced clip again, timed exactly as the trace was (images are not stored)."""
    clip = trace.meta["clip"]["path"]
    if not clip or not Path(clip).exists():
        raise FileNotFoundError(f"the traced clip {clip!r} is needed to replay policies (its images)")
    with open_source(clip, fps=trace.meta.get("fps")) as source:
        for frame in source:
            if frame.index >= len(trace):
                break
            yield Frame(frame.index, float(trace.t[frame.index]), frame.image, frame.source_id)


def _bytetrack(fps: float) -> Tracker:
    from heedful.tracking.bytetrack import ByteTrackTracker

    return ByteTrackTracker(frame_rate=fps)


# maintained trackers run on the offline `always` detections (no pose): named policies whose
# boxes and tracking metrics stand beside heedful's tracker's (docs/tracking.md)
TRACKER_YARDSTICKS: dict[str, Callable[[float], Tracker]] = {"always-bytetrack": _bytetrack}
OFFLINE = ("always", *TRACKER_YARDSTICKS)  # references fused on their own frame, not schedules


def default_policies() -> tuple[str, ...]:
    """:data:`POLICIES`, and the tracker yardsticks whose package is installed (``always-bytetrack``
    needs the ``supervision`` extra)."""
    import importlib.util

    extra = ("always-bytetrack",) if importlib.util.find_spec("supervision") is not None else ()
    return POLICIES + extra


def config_for(policy: str, base: Config) -> Config:
    """heedful's variants: ``heedful-paper`` (the paper's rewards), ``heedful-frame`` (whole-frame
    pose decisions), ``heedful-information`` (the detector valued in nats, not accuracy),
    ``heedful-drift`` (its box drift learned online), ``heedful-pose-drift`` (the whole-body pose's
    drift constants scaled by what its runs show, ``pose.learn_drift``), ``heedful-mot`` (boxes credited at IoU 0.5
    only, a tracking user's test), ``heedful-targets`` (each target-frame of credit counted as 1,
    not as its share of the frame's AP), ``heedful-pose-information`` (the pose gain in nats), ``heedful@W`` (the detector's worth W as one fixed price on device time, W over its default,
    for every module and the age triggers: the curve's knob; any heedful variant but the budget's
    takes it, e.g. ``heedful-uniform@W``), ``heedful-budget-P`` (P % of the device's time for all
    modules together, docs/budget.md). ``heedful-uniform`` changes no parameter, only the
    relevance model (:func:`relevance_for`)."""
    name, _, knob = policy.partition("@")
    cfg = base
    if name.startswith("heedful-budget-"):  # heedful-budget-P: P % of the device for all modules
        share = float(name.removeprefix("heedful-budget-")) / 100.0
        cfg = cfg.replace(budget={**cfg.budget, "device": BudgetSpec(share=share)})
    elif name == "heedful-paper":
        cfg = cfg.replace(variant="paper")
    elif name == "heedful-frame":
        cfg = cfg.replace(pose_mode="frame")
    elif name == "heedful-information":  # the detector valued in nats (the previous default)
        cfg = cfg.replace(detection=dataclasses.replace(cfg.detection, value="information"))
    elif name == "heedful-mot":  # boxes credited once they overlap by half (MOTA, IDF1's test)
        cfg = cfg.replace(
            detection=dataclasses.replace(cfg.detection, credit_iou_min=0.5, credit_iou_max=0.5)
        )
    elif name == "heedful-targets":  # each target-frame of credit counts 1 (not its AP share)
        cfg = cfg.replace(credit_share="target")
    elif name == "heedful-pose-information":  # the pose gain in nats (the previous default's)
        cfg = cfg.replace(pose=dataclasses.replace(cfg.pose, value="information"))
    elif name == "heedful-drift":  # the detector's drift learned from its residuals
        cfg = cfg.replace(detection=dataclasses.replace(cfg.detection, learn_drift=True))
    elif name == "heedful-pose-drift":  # the whole-body pose's drift scaled by what its runs show
        cfg = cfg.replace(pose=dataclasses.replace(cfg.pose, learn_drift=True))
    elif name.startswith("heedful") and name not in ("heedful", "heedful-uniform"):
        raise ValueError(
            f"unknown heedful variant {name!r}: heedful, heedful-uniform, heedful-paper, heedful-frame, "
            "heedful-information, heedful-mot, heedful-targets, heedful-pose-information, heedful-drift, "
            "heedful-budget-P (each may take @W)"
        )
    if knob:
        if "device" in cfg.budget:
            raise ValueError(f"{policy!r}: a budget variant takes no @W (the budget sets the price itself)")
        detector = cfg.worth_of("detector")
        assert detector is not None  # the detector always has a worth
        # W as a fixed price on device time: every module's lambda times W over the detector's
        # default worth, the age triggers priced by it (Config.device_price), so that the knob
        # moves every module's compute, the forced runs' too (docs/budget.md, "A fixed price")
        cfg = cfg.replace(device_price=float(knob) / detector)
    return cfg


def relevance_for(policy: str, objective: Objective | str | None = "generic") -> RelevanceModel | None:
    """The relevance model a policy runs with: a new :class:`TaskRelevance` of ``objective`` for
    ``heedful`` and its variants, :class:`UniformRelevance` (r = 1) for ``heedful-uniform``, None
    (the pipeline's uniform default) for the baselines, whose decisions do not read relevance."""
    name = policy.partition("@")[0]
    if name == "heedful-uniform":
        return UniformRelevance()
    if name.startswith("heedful"):
        return TaskRelevance(objective)
    return None


def _profile(costs: CostProfile | dict[str, float] | None) -> CostProfile:
    """A cost profile from what callers pass: a profile, a plain ``{"detector", "pose"}`` dict
    (no jitter, the default loop cost) or None (:data:`~heedful.bench.costs.DEFAULT_PROFILE`)."""
    if costs is None:
        return DEFAULT_PROFILE
    if isinstance(costs, CostProfile):
        return costs
    return CostProfile(costs.get("detector"), costs.get("pose"), DEFAULT_PROFILE.loop, 0.0, "given costs")


def replay(
    trace: Trace,
    policy: str,
    needs: Needs,
    base: Config | None = None,
    device: str = "shared",
    costs: CostProfile | dict[str, float] | None = None,
    objective: Objective | str | None = "generic",
    frames: Iterable[Frame] | None = None,
    charge_scheduler: bool = True,
    seed: int | None = None,
    pose_module: PoseModule | None = None,
    schedule: Schedule | None = None,
    hold_s: float = 0.0,
) -> list[SimFrame]:
    """Run one policy over the trace on the simulated clock (:func:`simulator`'s arguments)."""
    sim = simulator(
        trace, policy, needs, base, device, costs, objective, charge_scheduler, seed, pose_module, schedule,
        hold_s=hold_s,
    )  # fmt: skip
    return sim.run(frames_of(trace) if frames is None else frames)


def simulator(
    trace: Trace,
    policy: str,
    needs: Needs,
    base: Config | None = None,
    device: str = "shared",
    costs: CostProfile | dict[str, float] | None = None,
    objective: Objective | str | None = "generic",
    charge_scheduler: bool = True,
    seed: int | None = None,
    pose_module: PoseModule | None = None,
    schedule: Schedule | None = None,
    decider: Policy | None = None,
    lanes: dict[str, float] | None = None,
    offset_s: float = 0.0,
    hold_s: float = 0.0,
) -> StreamSimulator:
    """One policy over the trace on the simulated clock, ready to step, with the relevance model of
    :func:`relevance_for`. ``costs``: the cost profile (module costs, loop cost, jitter; ``seed``
    draws the jitter, None: none); ``frames``: the trace's images when the clip is not on disk
    (default: :func:`frames_of`); ``charge_scheduler=False`` charges no loop time; ``pose_module``:
    the pose module to answer pose runs (a :class:`~heedful.bench.crop_poses.ModelPose`: the real
    model on the policy's crops; default the trace's poses, :class:`TracePose`); ``schedule``: run
    that schedule instead of deciding (heedful.bench.oracle), with ``policy``'s configuration;
    ``decider``: that policy object instead of ``policy``'s (a stream's share of an arbiter,
    heedful.bench.multistream); ``lanes``, ``offset_s``: a device shared with other streams'
    simulators (:class:`~heedful.runtime.replay.StreamSimulator`); ``hold_s``: each frame held that
    long for the runs it started (``heedful run --hold-ms``, docs/streaming.md "Holding a frame")."""
    profile = _profile(costs)
    det = TraceDetector(trace, cost_ms=profile.detector)
    name = policy.partition("@")[0]
    yardstick = name in TRACKER_YARDSTICKS  # another tracker on the offline detections, no pose
    pose: PoseModule | None = None if yardstick else pose_module
    if pose is None and trace.layout is not None and not yardstick:
        pose = TracePose(trace, cost_ms=profile.pose)
    cfg = config_for(policy, base or Config())
    pipe = Pipeline(
        det,
        pose,
        cfg,
        relevance=relevance_for(policy, objective),
        policy=decider
        if decider is not None
        else make_policy("always" if yardstick else name, needs.oracle_sets())
        if schedule is None
        else SchedulePolicy(schedule),
        clock=time.thread_time,  # measured, for the `measured` section only: the clock charges the profile
        tracker=TRACKER_YARDSTICKS[name](_fps(trace)) if yardstick else None,
    )

    def det_ms(index: int) -> float:
        return det.run_ms(index) * profile.factor(seed, "detector", index)

    def pose_ms(index: int, boxes: np.ndarray) -> float:
        assert pose is not None
        return pose.run_ms(index, boxes) * profile.factor(seed, "pose", index)  # type: ignore[attr-defined]

    sim = StreamSimulator(
        pipe,
        det_ms,
        pose_ms if pose is not None else None,
        device=device,
        charge_scheduler=charge_scheduler,
        offline=name in OFFLINE,
        loop_ms=profile.loop,
        flow_ms=profile.flow,
        lanes=lanes,
        offset_s=offset_s,
        hold_s=hold_s,
    )
    return sim


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _scalar_leaves(m: dict[str, Any], prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in m.items():
        if isinstance(v, dict):
            out.update(_scalar_leaves(v, f"{prefix}{k}."))
        elif _is_number(v):
            out[f"{prefix}{k}"] = float(v)
    return out


def aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The mean over seeds of every numeric metric (nested dicts kept), with ``ci95``: the
    half-width of the 95 % Student-t interval of the mean of each, over the seeds (None for one
    seed: no spread to measure)."""
    if len(runs) == 1:
        return {**runs[0], "seeds": 1, "ci95": None}

    def mean(values: list[Any]) -> Any:
        if all(isinstance(v, dict) for v in values):
            keys = list(values[0])
            return {k: mean([v.get(k) for v in values]) for k in keys}
        nums = [v for v in values if _is_number(v)]
        if not nums:
            return values[0]
        if len(nums) < len(values):
            return None  # undefined on some seed
        m = float(np.mean(nums))
        return int(round(m)) if all(isinstance(v, int) for v in nums) and m.is_integer() else m

    out = {k: mean([r.get(k) for r in runs]) for k in runs[0]}
    leaves = [_scalar_leaves(r) for r in runs]
    n = len(runs)
    t = float(scipy_stats.t.ppf(0.975, n - 1))
    ci: dict[str, float] = {}
    for key in leaves[0]:
        vals = [lv[key] for lv in leaves if key in lv]
        if len(vals) == n:
            ci[key] = t * float(np.std(vals, ddof=1)) / np.sqrt(n)
    out["seeds"] = n
    out["ci95"] = ci
    return out


@dataclasses.dataclass
class ClipReplays:
    """Everything a replay of one policy on one clip needs, picklable (heedful.bench.pool sends it
    to each worker once): :meth:`run` replays a policy under every seed and scores it. The crop
    cache and the pose model are opened on first need in the process that runs, never pickled."""

    trace: Trace
    needs: Needs
    params: NeedParams
    base: Config | None
    device: str
    profile: CostProfile
    task: Objective
    charge_scheduler: bool
    seeds: int
    labels: MotSequence | None
    relevant: np.ndarray
    pose_factory: Callable[[], PoseModule] | None = None
    pose_cache: Path | None = None
    hold_s: float = 0.0

    def __post_init__(self) -> None:
        self._crops: CropPoseCache | None = None
        self._model: PoseModule | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.__post_init__()

    def _pose_module(self) -> ModelPose | None:
        if self.pose_factory is None or self.pose_cache is None or self.trace.layout is None:
            return None
        if self._crops is None:
            self._crops = CropPoseCache(self.pose_cache, self.trace.layout.num_keypoints)
        return ModelPose(
            self.trace, self.pose_factory, self._crops, cost_ms=self.profile.pose, model=self._model
        )

    def run(self, name: str, plan: list[Schedule] | None = None, keep: bool = False) -> dict[str, Any]:
        """Replay ``name`` (or its schedules ``plan``, one per seed) under every seed: ``metrics``
        (aggregated), ``schedules`` (one per seed), ``frames`` (the first seed's, when ``keep``),
        ``measured`` (wall-clock figures) and this run's crop-cache ``hits`` and ``misses``."""
        wall0 = time.perf_counter()
        runs, schedules, loop_ms, first = [], [], [], None
        hits = misses = 0
        for s in range(self.seeds):
            pose_module = self._pose_module()
            frames = replay(
                self.trace, name, self.needs, self.base, self.device, self.profile, self.task,
                charge_scheduler=self.charge_scheduler, seed=None if self.seeds == 1 else s,
                pose_module=pose_module, schedule=None if plan is None else plan[s], hold_s=self.hold_s,
            )  # fmt: skip
            if pose_module is not None:  # (each output was committed as stored)
                hits, misses = hits + pose_module.cache.hits, misses + pose_module.cache.misses
                pose_module.cache.hits = pose_module.cache.misses = 0
                self._model = pose_module.model  # built once, shared by this process's replays
            m = evaluate(frames, self.trace, self.needs, relevant=self.relevant)
            m.update(
                stream_scores(frames, self.trace, self.params.score_hi, self.params.conf_min, self.labels)
            )
            if name in TRACKER_YARDSTICKS:  # no pose module ran: its pose figures mean nothing
                m = {k: None if "pose" in k else v for k, v in m.items()}
            runs.append(m)
            schedules.append(Schedule.of(frames, name if plan is None else plan[s].config_of))
            loop_ms += [f.sched_ms for f in frames]
            if keep and first is None:
                first = frames
        measured = {
            "replay_s": time.perf_counter() - wall0,
            "loop_ms_mean": float(np.mean(loop_ms)) if loop_ms else float("nan"),
            "loop_ms_p95": float(np.percentile(loop_ms, 95)) if loop_ms else float("nan"),
        }
        return {
            "metrics": aggregate(runs),
            "schedules": schedules,
            "frames": first,
            "measured": measured,
            "hits": hits,
            "misses": misses,
        }

    def close(self) -> None:
        if self._crops is not None:
            self._crops.close()
            self._crops = None
        if self._model is not None and hasattr(self._model, "close"):
            self._model.close()
        self._model = None


def bench_trace(
    trace: Trace,
    policies: tuple[str, ...] | list[str] = POLICIES,
    sweeps: dict[str, list[str]] | None = None,
    base: Config | None = None,
    device: str = "shared",
    costs: CostProfile | dict[str, float] | None = None,
    need_params: NeedParams | None = None,
    progress: Any = None,
    objective: Objective | str | None = "generic",
    charge_scheduler: bool = True,
    seeds: int = 1,
    labels: MotSequence | None = None,
    pose_factory: Callable[[], PoseModule] | None = None,
    streams_dir: Path | None = None,
    pose_cache: Path | None = None,
    frontier: bool = True,
    workers: int = 1,
    hold_s: float | str = 0.0,
) -> tuple[dict[str, Any], dict[str, list[SimFrame]]]:
    """Every policy (and every sweep point) on one trace: ``(clip result, frames per policy)``.
    ``objective`` drives heedful's relevance and the reference relevant set; ``seeds`` > 1 runs
    each policy under that many cost-jitter seeds (mean and ``ci95``; 1: no jitter); ``labels``:
    the clip's human labels (stream_ap_gt, MOTA, IDF1, HOTA); ``pose_factory``: the real pose
    model, for pose runs on the policies' own crops (:mod:`heedful.bench.crop_poses`; default the
    trace's poses; picklable when ``workers`` > 1); ``streams_dir``: where each policy's streaming
    outputs are written (:mod:`heedful.bench.streams`); ``pose_cache``: the crop cache file of the
    real pose outputs (default: a temporary one, kept for this call only); ``frontier``: also
    search the clairvoyant ``oracle-frontier`` curve (heedful.bench.oracle; needs the sweeps);
    ``workers``: processes replaying policies side by side (heedful.bench.pool; the figures do not
    depend on it); ``hold_s``: every policy's frames held that long for the runs they started, or
    ``"frame"`` (:func:`simulator`; ``always`` waits for every run anyway). The result's
    ``measured`` entry holds the wall-clock measurements (the loop's measured time, replay
    seconds), kept apart from the figures."""
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    hold = check_hold(hold_s)  # before any work
    profile = _profile(costs)
    p = need_params or NeedParams()
    needs = compute_needs(trace, p)
    task = resolve_objective(objective)  # once: a sentence is embedded once, not per replay
    relevant = relevant_references(trace, relevance_over_trace(trace, task))
    if labels is not None:
        _check_labels(labels, trace)
    results: dict[str, Any] = {}
    timelines: dict[str, list[SimFrame]] = {}
    curves: dict[str, list[dict[str, Any]]] = {}
    measured: dict[str, Any] = {}
    sweep_points = sweeps if sweeps is not None else SWEEPS
    names = list(policies)
    for points in sweep_points.values():
        names += [q for q in points if q not in names]
    tmp: tempfile.TemporaryDirectory[str] | None = None
    real_poses = pose_factory is not None and trace.layout is not None
    if real_poses and pose_cache is None:
        tmp = tempfile.TemporaryDirectory(prefix="heedful-crops-")
        pose_cache = Path(tmp.name) / "poses.sqlite"
    context = ClipReplays(
        trace, needs, p, base, device, profile, task, charge_scheduler, seeds, labels, relevant,
        pose_factory if real_poses else None, pose_cache if real_poses else None, hold,
    )  # fmt: skip
    schedules: dict[str, list[Schedule]] = {}
    scored: dict[str, dict[str, Any]] = {}
    cache_counts = [0, 0]

    def tick() -> None:
        if progress is not None:
            progress.update(1)

    def count(done: dict[str, Any]) -> dict[str, Any]:
        cache_counts[0] += done["hits"]
        cache_counts[1] += done["misses"]
        return done

    runner = Runner(context, workers)
    try:
        jobs = [(name, None, name in policies) for name in names]
        for name, done in zip(names, runner.map(jobs, tick)):
            metrics = count(done)["metrics"]
            if name not in OFFLINE:  # the offline references are not streaming schedules
                schedules[name] = done["schedules"]
                scored[name] = metrics
            measured[name] = done["measured"]
            if name in policies:
                results[name] = metrics
                timelines[name] = done["frames"]
                if streams_dir is not None:
                    write_streams(streams_dir / name, done["frames"], trace)
            for family, points in sweep_points.items():
                if name in points:
                    curves.setdefault(family, []).append({"policy": name, **metrics})
        if frontier and sweep_points:
            wall0 = time.perf_counter()
            axes = [key for axis, key in FRONTIER_AXES.items() if axis != "idf1" or labels is not None]

            def run_schedules(plans: list[list[Schedule]]) -> list[dict[str, Any]]:
                jobs = [(plan[0].config_of, plan, False) for plan in plans]
                return [count(done)["metrics"] for done in runner.map(jobs)]

            curves["oracle-frontier"] = oracle_frontier(schedules, scored, run_schedules, trace, p, axes)
            measured["oracle_frontier_s"] = time.perf_counter() - wall0
    finally:
        runner.close()
        if tmp is not None:
            tmp.cleanup()
    measured["workers"] = workers
    if real_poses:
        measured["pose_cache"] = {"file": str(pose_cache), "hits": cache_counts[0], "misses": cache_counts[1]}
    clip = {
        "frames": len(trace),
        "fps": _fps(trace),
        "device": device,
        "hold_ms": 1000.0 * hold if np.isfinite(hold) else HOLD_FRAME,
        "costs": profile.to_dict() if costs is not None else {**profile.to_dict(), "default": True},
        "seeds": seeds,
        "pose_outputs": "model" if pose_factory is not None else "trace",
        "labels": "mot15" if labels is not None else "reference",
        "truncated": bool(trace.meta.get("truncated")),
        "policies": results,
        "curves": curves,
        "need_params": dataclasses.asdict(p),
        "relevance": reference_relevance(trace, relevant, task, p.score_hi),
        "trace": {
            k: trace.meta.get(k)
            for k in (
                "detector",
                "pose",
                "fps",
                "clip",
                "truncated",
                "stopped",
                "short_of_header",
                "frames_declared",
            )
        },
        "measured": measured,
    }
    if labels is not None:
        clip["labels_source"] = {"name": labels.name, "folder": str(labels.folder), "length": labels.length}
    return clip, timelines


def _check_labels(labels: MotSequence, trace: Trace) -> None:
    """A trace cut by ``--max-frames`` is scored against the labels' first frames; a trace of the
    whole clip must have the labels' length (check_length names both counts)."""
    cut = (trace.meta.get("settings") or {}).get("max_frames")
    if cut is not None and len(trace) == cut and cut < labels.length:
        return
    check_length(labels, len(trace))


def reference_relevance(
    trace: Trace, relevant: np.ndarray, objective: Objective, score_hi: float
) -> dict[str, Any]:
    """The reference relevant set of a clip: its objective, and per class the confident reference
    detections (object-frames) that are relevant, ``[relevant, all]``, with the share over all."""
    confident = trace.det_score >= score_hi
    names = trace.class_names[trace.det_class[confident]] if confident.any() else np.zeros(0, object)
    rel = relevant[confident]
    by_class = {
        str(c): [int(rel[names == c].sum()), int((names == c).sum())] for c in sorted(set(names.tolist()))
    }
    return {
        "objective": objective.name,
        "boxes": int(confident.sum()),
        "relevant_boxes": int(rel.sum()),
        "relevant_share": float(rel.mean()) if len(rel) else None,
        "by_class": by_class,
    }


def _fps(trace: Trace) -> float:
    steps = np.diff(trace.t)
    return float(1.0 / np.median(steps)) if len(steps) else float("nan")


def machine() -> dict[str, Any]:
    return {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version()}
