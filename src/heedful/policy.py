"""Policies: who decides, per frame, which modules run. heedful's own is :class:`HeedfulPolicy`.

A policy sees the pipeline's state (tracks, poses carried, scene analysis of this frame) through
a :class:`~heedful.pipeline.FrameContext` and returns a :class:`~heedful.scheduler.Decision` per
module (for the pose module also the people to run on). The loop, the tracker and the estimation
while skipped are the pipeline's and shared by every policy, so baselines differ from heedful only
in their decisions (``heedful.bench.policies``).

:class:`HeedfulPolicy` prices what a run would add (in heedful's default the box-AP and
keypoint-AP credit it restores, each target's credit counted as its share of the frame's AP;
information in the paper variant): rewards from ``rewards/`` (both variants), the
selector of ``scheduler.py`` (per person or per frame), lambdas from the config, ``worth`` or a
budget controller.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from heedful.rewards import accuracy as acc_rewards
from heedful.rewards import detection as det_rewards
from heedful.rewards import pose as pose_rewards
from heedful.rewards.common import reward
from heedful.rewards.learned import ArrivalScale, ChangeClock, DriftScale, GroupDriftScales, RunGap
from heedful.scheduler import (
    SHARED_REFERENCE_PERIOD_S,
    BudgetController,
    Decision,
    DevicePrice,
    cap_targets,
    decide,
    decide_targets,
    priced_out,
)
from heedful.tracking import kalman

if TYPE_CHECKING:
    from heedful.context import FrameContext, Loop
    from heedful.stages.base import Stage
    from heedful.stages.pose import PoseStage
    from heedful.tracking.tracker import UpdateResult


class Policy:
    """Base class: override :meth:`detector` and :meth:`pose`; :meth:`bind` is called once."""

    name = "policy"

    def bind(self, pipe: Loop) -> None:
        self.pipe = pipe

    def decide(self, stage: Stage, ctx: FrameContext) -> tuple[Decision, list[int]]:
        """``stage``'s decision on this frame and, for a stage on people, the targets chosen: the
        built-in stages by :meth:`detector` and :meth:`pose`, any other by :meth:`other`
        (``stage.decide_with`` picks)."""
        return stage.decide_with(self, ctx)

    def other(self, stage: Stage, ctx: FrameContext) -> tuple[Decision, list[int]]:
        """A declared stage beyond the detector and pose (stages/base.py)."""
        raise NotImplementedError(f"policy {self.name!r} does not schedule stage {stage.name!r}")

    def keypoints(self, stage: Stage, ctx: FrameContext) -> tuple[Decision, list[int]]:
        """A keypoint stage on people (stages/pose.py): the whole-body ``pose`` by :meth:`pose`,
        a part (``body``, ``hands``, ``face``) as any other declared stage by default."""
        return self.pose(ctx) if stage.name == "pose" else self.other(stage, ctx)

    def detector(self, ctx: FrameContext) -> Decision:
        raise NotImplementedError

    def pose(self, ctx: FrameContext) -> tuple[Decision, list[int]]:
        raise NotImplementedError

    def account(self, ctx: FrameContext, charged_ms: dict[str, float]) -> None:
        """Called once per frame with the compute charged to each module on it."""

    @property
    def lams(self) -> dict[str, float]:
        return {}


@dataclass
class _Part:
    """What heedful learns per keypoint stage: the keypoints its lambda is priced for (valued in
    information; None: priced per person), whether that lambda waits for the first run's count,
    the frames between a person's runs (the horizon of a run's value, learned online), and the
    people there were at its last run (a person leaving is a trigger in the frame mode)."""

    kp_ref: float | None
    lam_pending: bool
    drift: GroupDriftScales  # its carry scale per keypoint group, learned from its runs
    gap: RunGap = field(default_factory=RunGap)
    persons_at_last: set[int] = field(default_factory=set)
    last_start: float | None = None  # when a run of it last started (on anyone)
    change_at_run: dict[int, float] = field(default_factory=dict)  # each person's ChangeClock then


class HeedfulPolicy(Policy):
    """The method: run a module iff its gain exceeds its priced cost, or G1 (the gains in box-AP
    and keypoint-AP credit in heedful's default, in nats in the paper variant)."""

    name = "heedful"

    def bind(self, pipe: Loop) -> None:
        super().bind(pipe)
        cfg = pipe.config
        self._lams = {"detector": cfg.lam("detector", pipe.detector.cost.prior_ms)}
        per_keypoint = cfg.pose_value == "information"
        # what heedful learns per keypoint stage (the whole-body pose, or each part)
        self._parts: dict[str, _Part] = {}
        for name, stage in pipe.stages.items():
            if stage.role == "keypoints":
                module = stage.module
                produced = getattr(module, "produced_mask", None)
                count = module.layout.num_keypoints if produced is None else int(np.sum(produced))
                self._lams[name] = cfg.lam(
                    name, module.cost.prior_ms, count, pipe.detector.cost.prior_ms, keypoint_stage=True
                )
                # valued in information: the keypoints (summed confidence) the lambda was priced
                # for; heedful prices each person's run by the keypoints it will produce relative
                # to these (docs/rewards.md). Valued in accuracy a run is priced per person (its
                # crop); a configured lambda is kept as it is
                fixed = name in cfg.lambdas or not per_keypoint
                drift = GroupDriftScales.for_layout(module.layout)
                self._parts[name] = _Part(None if fixed else float(count), not fixed, drift)
            elif not stage.builtin:  # declared stages: the detector's price per ms
                self._lams[name] = cfg.lam(
                    name, stage.module.cost.prior_ms, detector_ms=pipe.detector.cost.prior_ms
                )
        self.budgets = {
            name: BudgetController(
                target_ms_per_s=spec.ms_per_s or 1.0,
                lam=self._lams[name],
                ceiling=spec.spend == "up-to",
            )
            for name, spec in cfg.budget.items()
            if name in self._lams
        }
        # one price on device time (docs/budget.md): a multiplier on every module's lambda, set
        # by a controller on the compute of all modules together, else fixed (Config.device_price)
        self.device_price = cfg.device_price
        self._shared = False  # priced by a price shared with other streams (share_device)
        spec = cfg.budget.get("device")
        self.device_budget: BudgetController | DevicePrice | None = (
            None
            if spec is None
            else BudgetController(
                target_ms_per_s=spec.ms_per_s or 1000.0 * (spec.share or 1.0),
                lam=1.0,
                ceiling=spec.spend == "up-to",
            )
        )
        self._expected_arrivals = 0.0  # unseen arrivals expected since the detector last ran
        self._arrivals_t: float | None = None  # the frame they were last integrated on
        self._expected_at_start = 0.0  # ... when the run in flight started
        self._detector_started: float | None = None  # time of the last detector start
        self._detector_fused = 0  # detector results fused so far
        self._fused_since_start = True  # the last detector run started has been fused
        # learned online from the detector's own runs (heedful variant; docs/rewards.md)
        self.drift = DriftScale()
        self.arrivals = ArrivalScale()
        self._new_object_info: dict[tuple[int, int], float] = {}  # frame size -> nats of a new box
        self._new_object_credit: dict[tuple[int, int], float] = {}  # frame size -> credit of one
        # the IoU thresholds a held box is credited at (the config is frozen: once)
        self._iou_thresholds = acc_rewards.iou_thresholds(
            cfg.detection.credit_iou_min, cfg.detection.credit_iou_max
        )
        # the detector valued in accuracy: frames held since the last fused detection (and the
        # time of the last one counted)
        self._held_frames = 0
        self._held_t: float | None = None
        self._frames_since_start = 0
        self.detector_gap = RunGap()  # frames between detector starts, learned online
        # the seconds of movement each track's patch showed (pose.drift_clock "change")
        self.change_clock = ChangeClock(cfg.scene.epsilon)
        self._change_t: float | None = None  # the frame it was last advanced on

    @property
    def lams(self) -> dict[str, float]:
        return self._lams

    def share_device(self, price: DevicePrice) -> None:
        """Price device time by ``price`` (a :class:`~heedful.scheduler.SharedBudget`'s member:
        one price for every stream on the device) instead of this stream's own controller; the
        age triggers are priced as under a device budget, and the gains are weighted by the
        stream's frame period (:meth:`_value_scale`; docs/scale.md)."""
        self.device_budget = price
        self._shared = True

    @property
    def priced_ages(self) -> bool:
        """Whether the age triggers are priced (heedful's variant): under a device budget (shared
        with other streams or this stream's own) and at a fixed device price other than 1, where
        a stale module's value floor is its base price times its age over its maximum age, so
        that the price of device time defers it too (:meth:`_age_floor`; docs/budget.md)."""
        cfg = self.pipe.config
        return cfg.variant == "heedful" and (self.device_budget is not None or cfg.device_price != 1.0)

    def _value_scale(self) -> float:
        """What one frame of this stream's accuracy is worth against another stream's on a shared
        device: its frame period over ``SHARED_REFERENCE_PERIOD_S`` (1 alone). The gains are in
        frames of accuracy (a held estimate's expected loss times the frames it is held), and a
        stream's accuracy is a mean over its frames: a frame of a 10 FPS stream stands for 0.1 s
        of the world, one of a 30 FPS stream for a third of that, so without the weight one price
        across streams buys the fast streams three times the accuracy per second it should."""
        if not self._shared:
            return 1.0
        return self.pipe.timebase.mean_dt / SHARED_REFERENCE_PERIOD_S

    # -- declared stages ----------------------------------------------------------------------
    def other(self, stage: Stage, ctx: FrameContext) -> tuple[Decision, list[int]]:
        """A declared stage beyond detector and pose, priced by its own value (``stage.value``, in
        the detector's unit) against its cost at its lambda: the configured one, else the
        detector's worth per ms of device time (one price per ms; docs/extending.md). A stage on
        people is not priced by this policy yet: it says so."""
        if stage.runs_on != "frame":
            raise NotImplementedError(
                f"heedful's policy prices declared stages on the whole frame; {stage.name!r} runs on people"
            )
        value = stage.value(ctx)
        gain = max(float(value.gain), 0.0) * self._value_scale()
        cost = float(stage.module.cost_ms)
        lam = self._lams[stage.name] * self.device_price
        rho = reward(gain, lam, cost)
        why = value.why if value.g1 else ""
        return Decision(
            stage.name, value.g1, why, gain, cost, lam, rho, decide(rho, value.g1), terms=value.terms
        ), []

    # -- detector ---------------------------------------------------------------------------
    def detector(self, ctx: FrameContext) -> Decision:
        pipe = self.pipe
        cfg, tr, analysis = pipe.config, pipe.tracker, ctx.analysis
        paper = cfg.variant == "paper"
        g1, why = (True, "first frame") if analysis.first else self._detector_trigger(ctx)
        rel = pipe.relevance_of(tr.ids)
        _, hph, r = kalman.project_blocks(tr.mean, tr.prior_blocks, cfg.tracker.kalman)
        terms: dict[str, float] = {}
        if paper:
            terms["tracks"] = float(det_rewards.gain_paper(hph, r, rel).sum())
        else:  # weighted by the chance the track is real: its last detection score; the predicted
            # variance scaled by the drift learned from the detector's residuals (docs/rewards.md)
            if cfg.detection.learn_drift:
                hph = hph * self.drift.scales(tr.ids)[:, None]
            if cfg.detection.value == "accuracy":
                terms = self._held_value(ctx, hph, r, rel * tr.score)
            else:
                terms["tracks"] = float(det_rewards.gain_mutual_information(hph, r, rel * tr.score).sum())
                terms["discovery"] = self._discovery_gain(ctx) * self.arrivals.scale
        scale = self._value_scale()  # 1 alone
        terms = {name: value * scale for name, value in terms.items()}
        gain = max(sum(terms.values()), 0.0)
        cost = pipe.detector.cost_ms
        lam = self._lams["detector"] * self.device_price
        limit, started = cfg.detection.max_age_s, self._detector_started
        if self.priced_ages and limit is not None and started is not None:
            # under a device budget (or a fixed price) the age trigger is priced, at every age: the
            # run's value is at least the base price times its age over its maximum age, so that a stale
            # detector runs unless the budget has raised the price of device time, and a budget
            # the scene's value cannot spend is spent by age (docs/budget.md)
            floor = float(self._age_floor("detector", cost, ctx.t - started, limit))
            if g1 and why == "detector stale":  # forced only past the floor (Config.max_overdue)
                over = cfg.max_overdue
                g1 = over is not None and ctx.t - started > over * limit
                why = "age floor" if g1 else why
            terms["age"] = max(floor - gain, 0.0)
            gain = sum(terms.values())
        rho = reward(gain, lam, cost)
        return Decision("detector", g1, why if g1 else "", gain, cost, lam, rho, decide(rho, g1), terms=terms)

    def _held_value(
        self, ctx: FrameContext, hph: np.ndarray, r: np.ndarray, weight: np.ndarray
    ) -> dict[str, float]:
        """The detector's value in accuracy (docs/rewards.md, "Value in accuracy"): per term, this
        frame's loss L in object-frames of box-AP credit times the horizon, the frames the
        estimates would otherwise be held: the gap between detector starts learned online, or the
        frames held since the last fused detection when longer (rewards/accuracy.py: held_value).
        The terms: the tracks' (a detection's gain in expected credit over the held boxes) and the
        unseen objects' (the arrivals expected since the detector last started, scaled by those
        its runs really found, each worth a detection's credit)."""
        p = self.pipe.config.detection
        frame = ctx.frame
        size = (frame.width, frame.height)
        credit = self._new_object_credit.get(size)
        if credit is None:  # the credit of a detection of a typical new box: once per frame size
            state = self._typical_new_box(frame.width, frame.height)
            r_typ = kalman.measurement_variances(state, self.pipe.config.tracker.kalman)
            credit = float(acc_rewards.box_credit(state[:, 2:4], r_typ, self._iou_thresholds)[0])
            self._new_object_credit[size] = credit
        tr = self.pipe.tracker
        new_share = 1.0
        if self.pipe.config.credit_share == "metric":  # each box's share of the frame's AP
            weight = weight * acc_rewards.metric_shares(tr.class_id)
            new_share = 1.0 / (len(tr) + 1)
        tracks = acc_rewards.track_loss(tr.mean[:, 2:4], hph, r, weight, self._iou_thresholds)
        loss = {
            "tracks": float(tracks.sum()),
            "discovery": self._expected_unseen(ctx)
            * self.arrivals.scale
            * p.new_object_relevance
            * credit
            * new_share,
        }
        if ctx.t != self._held_t:  # once per frame
            self._held_t = ctx.t
            self._held_frames += 1
            self._frames_since_start += 1
        horizon = max(self._held_frames, self.detector_gap.frames or 0.0)
        return {name: acc_rewards.held_value(horizon, value) for name, value in loss.items()}

    def _expected_unseen(self, ctx: FrameContext) -> float:
        """Unseen arrivals expected since the detector last started: the arrival rate integrated
        over the frames since (once per frame)."""
        p = self.pipe.config.detection
        if ctx.dt is not None and ctx.t != self._arrivals_t:
            self._arrivals_t = ctx.t
            rate = det_rewards.arrival_rate(
                ctx.analysis.bg_cr, p.discovery_rate_hz, p.change_rate_hz, p.reference_cr
            )
            self._expected_arrivals += rate * ctx.dt
        return self._expected_arrivals

    def _typical_new_box(self, width: int, height: int) -> np.ndarray:
        """(1, 8) the filter state of a newly found box of ``detection.typical_box_fraction`` of the
        frame (size only: centre and velocities 0), for the discovery terms of both values."""
        frac = self.pipe.config.detection.typical_box_fraction
        return np.array([[0.0, 0.0, frac * width, frac * height, 0.0, 0.0, 0.0, 0.0]])

    def _discovery_gain(self, ctx: FrameContext) -> float:
        p = self.pipe.config.detection
        frame = ctx.frame
        self._expected_unseen(ctx)
        info = self._new_object_info.get((frame.width, frame.height))
        if info is None:  # depends on the frame size only: computed once per size
            box = self._typical_new_box(frame.width, frame.height)
            r_typ = kalman.measurement_noise(box, self.pipe.config.tracker.kalman)[0]
            info = det_rewards.new_object_information(frame.width, frame.height, r_typ)
            self._new_object_info[(frame.width, frame.height)] = info
        return det_rewards.discovery_gain(self._expected_arrivals, info, p.new_object_relevance)

    def _detector_trigger(self, ctx: FrameContext) -> tuple[bool, str]:
        """The detector's hard trigger after the first frame. Paper: a background change (Eq. G1).
        heedful: a background change is priced by the discovery term instead, and the trigger is
        the detector's maximum age, ``detection.max_age_s`` since its last start while a track
        exists (so that no track is carried forever, whatever the prices), and a scene cut (every
        carried track is wrong after one: the held value's continuity does not hold)."""
        cfg = self.pipe.config
        if cfg.variant == "paper":
            return bool(ctx.analysis.bg_changed), "background change"
        if ctx.analysis.cut:
            return True, "scene cut"
        limit = cfg.detection.max_age_s
        started = self._detector_started
        if limit is not None and started is not None and len(self.pipe.tracker) and ctx.t - started > limit:
            return True, "detector stale"
        return False, ""

    def _age_floor(
        self, module: str, cost: float | np.ndarray, age: float | np.ndarray, limit: float
    ) -> np.ndarray:
        """A module's value floor under a device budget: its base price (``cost`` ms at its own
        lambda, just above) times how overdue it is, its ``age`` over its maximum age ``limit``
        (>= 1 once stale), so that it runs once the price of device time is below it: a stale
        one at any finite price, eventually, and any one once the budget has made device time
        cheap enough (an under-spent budget; docs/budget.md)."""
        overdue = np.maximum(np.asarray(age, float), 0.0) / limit
        return self._lams[module] * np.asarray(cost, float) * (1.0 + 1e-6) * overdue

    def detector_submitted(self, t: float | None = None) -> None:
        """The detector was started (at ``t``): what entered unseen is about to be seen."""
        self._expected_at_start = self._expected_arrivals
        self._expected_arrivals = 0.0
        if self._detector_started is not None:
            self.detector_gap.observe(self._frames_since_start)
        self._frames_since_start = 0
        self._fused_since_start = False
        if t is not None:
            self._detector_started = t

    def detections_fused(self, result: UpdateResult) -> None:
        """A detector result was fused: its residuals and births are the labels the drift and
        arrival scales learn from (heedful variant; the first run only starts the tracks)."""
        if self.pipe.config.variant == "paper":
            return
        self._held_frames = 0  # the held estimates start again from here
        self.drift.observe(result.residuals)
        self.drift.forget(result.died)
        if self._detector_fused > 0:
            self.arrivals.observe(self._expected_at_start, len(result.born))
        self._detector_fused += 1
        self._fused_since_start = True

    # -- pose -------------------------------------------------------------------------------
    def pose(self, ctx: FrameContext) -> tuple[Decision, list[int]]:
        return self.keypoints(self.pipe.stages["pose"], ctx)

    def keypoints(self, stage: Stage, ctx: FrameContext) -> tuple[Decision, list[int]]:
        """A keypoint stage's decision (the whole-body pose or a part): per person, the credit (or
        information) a run would restore against its price, with heedful's triggers."""
        pipe, part = self.pipe, self._parts[stage.name]
        stage = cast("PoseStage", stage)  # a keypoint stage: its memory and runs in flight
        self._advance_change(ctx)
        memory = stage.memory
        cfg, tr = pipe.config, pipe.tracker
        idx = pipe.person_index()
        ids = tr.ids[idx]
        id_list = ids.tolist()
        persons = set(id_list)
        slots = memory.slots(id_list)  # -1: never posed
        age = self._pose_age(ctx, slots, stage)
        horizon = self._pose_horizon(age, stage)
        gains = self.pose_gains(ctx, idx, slots, horizon, stage) * self._value_scale()
        pending = stage.pending
        running = (
            np.array([tid in pending for tid in id_list], dtype=bool) if pending else np.zeros(len(ids), bool)
        )
        new = (slots < 0) & ~running
        stale = self._stale(slots, running, age, stage)
        left = bool(part.persons_at_last - persons) and any(tid in part.persons_at_last for tid in ctx.died)
        cost = stage.module.cost_ms
        lam = self._lams[stage.name] * self.device_price
        run_cost = cost * self._price_scale(slots, stage)  # (n,) ms each person's run is priced at
        price = lam * run_cost  # (n,) nats each person's run must beat
        limit = cfg.pose.max_age_s
        if self.priced_ages and limit is not None:
            # under a device budget (or a fixed price) the staleness trigger is priced at every
            # age (as the detector's): a person posed before is worth at least the base price
            # times its pose's age over the maximum age, unless its run is in flight
            floor = self._age_floor(stage.name, run_cost, age, limit)
            gains = np.where((slots >= 0) & ~running, np.maximum(gains, floor), gains)
            waited = np.maximum(ctx.t - tr.born_t[idx], 0.0)
            stale, floored = self._floor_target(ctx, part, slots, running, age, waited + limit, limit)
            # at a fixed price a person entering is still posed at once (``new`` as it is: a short
            # track would never be posed at a dear price, docs/budget.md)
            if self.device_budget is not None:
                entering, new = new, floored
                # under a budget a person never posed is priced too, as due as a stale pose when
                # first tracked and more so with every second it waits: the trigger may only raise
                # a run's value, so that a crowd walking in cannot spend the budget by force
                entered = self._age_floor(stage.name, run_cost, waited + limit, limit)
                gains = np.where(entering, np.maximum(gains, entered), gains)
        any_new, any_stale = bool(new.any()), bool(stale.any())
        if cfg.pose_mode == "frame":
            g1 = any_new or left or any_stale
            why = (
                "person entered"
                if any_new
                else ("person left" if left else ("pose stale" if any_stale else ""))
            )
            total_cost = cost * len(ids)
            rho = float(gains.sum() - price.sum())
            run = np.full(len(ids), decide(rho, g1) and len(ids) > 0)
        else:
            run = decide_targets(gains, run_cost, lam, new | stale)
            if cfg.variant == "heedful":  # one run at a time: the best targets first
                run = cap_targets(
                    run,
                    self._priority(age, gains - price, run_cost, new, stale),
                    self._max_targets(cost),
                )
            if self._fresh_boxes_next(ctx):  # people posed before wait a frame for the fresh boxes
                run &= slots < 0
            g1 = any_new or any_stale
            why = "person entered" if any_new else ("pose stale" if any_stale else "")
            # the frame's reward: the summed reward of the people chosen, else the best one's
            per_reward = gains - price
            rho = float(per_reward[run].sum()) if run.any() else float(per_reward.max(initial=-lam * cost))
        chosen = ids[run].tolist()
        if cfg.pose_mode != "frame":
            total_cost = cost * max(len(chosen), 1)
        g_list = gains.tolist()
        per = {
            tid: {"gain": g, "reward": g - pr, "g1": n or st, "run": r}
            for tid, g, pr, n, st, r in zip(
                id_list, g_list, price.tolist(), new.tolist(), stale.tolist(), run.tolist()
            )
        }
        if chosen:
            part.persons_at_last = persons
        gain = float(sum(g_list))
        return Decision(stage.name, g1, why, gain, total_cost, lam, rho, bool(chosen), per), chosen

    def _fresh_boxes_next(self, ctx: FrameContext) -> bool:
        """heedful (``pose.after_detection``): whether a pose run on people posed before should wait
        a frame, because the detector was started on this frame, is not fused yet and is expected
        (its cost estimate) back before the next frame: the crops are then cut from, and the poses
        anchored to, the boxes it corrects (docs/rewards.md, "A pose anchored to fresh boxes")."""
        pipe = self.pipe
        if pipe.config.variant != "heedful" or not pipe.config.pose.after_detection:
            return False
        if self._detector_started != ctx.t or self._fused_since_start:
            return False
        period = pipe.timebase.mean_dt
        return bool(np.isfinite(period) and pipe.detector.cost_ms / 1000.0 <= period)

    def _floor_target(
        self,
        ctx: FrameContext,
        part: _Part,
        slots: np.ndarray,
        running: np.ndarray,
        age: np.ndarray,
        due_for: np.ndarray,
        limit: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Under a device budget, the people a keypoint stage is forced on, (stale, new): none
        (every age is priced), unless ``Config.max_overdue`` sets a floor: once the stage has not
        started on this stream for ``max_overdue`` times its maximum age ``limit``, the one person
        who has waited longest (``age`` since their last run, ``due_for`` for people never run
        on) and longer than that, so that the floor costs one run per period, not one per person."""
        n = len(slots)
        stale, new = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        over = self.pipe.config.max_overdue
        if over is None or not n:
            return stale, new
        if part.last_start is not None and ctx.t - part.last_start <= over * limit:
            return stale, new
        wait = np.where(running, -np.inf, np.where(slots >= 0, age, due_for))
        j = int(np.argmax(wait))
        if wait[j] > over * limit:
            (stale if slots[j] >= 0 else new)[j] = True
        return stale, new

    @staticmethod
    def _priority(
        age: np.ndarray, reward: np.ndarray, run_cost: np.ndarray, new: np.ndarray, stale: np.ndarray
    ) -> np.ndarray:
        """Who goes first when a run holds fewer people than were chosen: people never posed, then
        people whose pose is stale (the oldest first, so that none waits forever), then the rest
        by reward per ms (docs/rewards.md, "One run at a time")."""
        per_ms = np.clip(reward / np.maximum(run_cost, 1e-9), -1e6, 1e6)
        return np.where(new, 4e6, np.where(stale, 2e6 + np.minimum(age, 1e6), per_ms))

    def _max_targets(self, crop_ms: float) -> int | None:
        """The crops one pose run may hold: those of ``crop_ms`` each that fit in
        ``pose.max_run_frames`` frame periods, at least one (None: no cap, or no period known)."""
        frames = self.pipe.config.pose.max_run_frames
        period_ms = self.pipe.timebase.mean_dt * 1000.0
        if frames is None or not np.isfinite(period_ms) or period_ms <= 0:
            return None
        return max(int(frames * period_ms // max(crop_ms, 1e-9)), 1)

    def _price_scale(self, slots: np.ndarray, stage: PoseStage | None = None) -> np.ndarray:
        """heedful: each person's run priced by the keypoints it is expected to produce (the summed
        confidence of that person's last run) over those the pose lambda was priced for, so that
        ``worth`` means nats per produced keypoint for every person, whether the backend finds a
        whole body with face and hands or the body alone. 1 in the paper variant, with a
        configured lambda, and for people never posed (or whose last run found nobody).
        ``slots``: the people's rows in the stage's memory table (-1: never posed; ``stage``: the
        keypoint stage, default the whole-body pose)."""
        stage = stage or cast("PoseStage", self.pipe.stages["pose"])
        ref = self._parts[stage.name].kp_ref
        table = stage.memory.table
        if ref is None or ref <= 0 or self.pipe.config.variant != "heedful" or table is None:
            return np.ones(len(slots))
        have = (slots >= 0) & ~table.empty[slots]
        return np.where(have, table.confidence_sum[slots] / ref, 1.0)

    def _pose_age(self, ctx: FrameContext, slots: np.ndarray, stage: PoseStage) -> np.ndarray:
        """(n,) seconds since each person's last run of ``stage`` (0 for people never run on)."""
        table = stage.memory.table
        known = slots >= 0
        age = np.zeros(len(slots))
        if table is not None and known.any():
            age[known] = ctx.t - table.t_last[slots[known]]
        return age

    def _stale(self, slots: np.ndarray, running: np.ndarray, age: np.ndarray, stage: PoseStage) -> np.ndarray:
        """heedful's staleness trigger: people whose last pose run is older than ``pose.max_age_s``
        (docs/rewards.md, ``age``: :meth:`_pose_age`) and not running now; never in the paper
        variant."""
        cfg = self.pipe.config
        limit = cfg.pose.max_age_s
        if cfg.variant != "heedful" or limit is None or stage.memory.table is None:
            return np.zeros(len(slots), dtype=bool)
        return (slots >= 0) & ~running & (age > limit)

    def pose_gains(
        self,
        ctx: FrameContext,
        idx: np.ndarray,
        slots: np.ndarray | None = None,
        horizon: np.ndarray | None = None,
        stage: PoseStage | None = None,
    ) -> np.ndarray:
        """Per-person pose gain of the people at tracker rows ``idx``, this policy's variant and
        unit (person-frames of keypoint-AP credit over the horizon, or nats; ``slots``: their rows
        in the pose memory's table, and ``horizon``: :meth:`_pose_horizon`, computed when not
        given; ``stage``: the keypoint stage, default the whole-body pose)."""
        pipe = self.pipe
        stage = stage or cast("PoseStage", pipe.stages["pose"])
        module, memory = stage.module, stage.memory
        cfg, tr, pp, t = pipe.config, pipe.tracker, pipe.config.pose, ctx.t
        n = len(idx)
        if not n:
            return np.zeros(0)
        layout = module.layout
        k = layout.num_keypoints
        person_ids = tr.ids[idx].tolist()
        if slots is None:
            slots = memory.slots(person_ids)
        wh = np.maximum(tr.mean[idx, 2:4], 1.0)
        w, h = wh[:, 0], wh[:, 1]
        swh = np.sqrt(tr.prior_blocks[idx, 0, 2:4])  # prior std of w, h
        sw, sh = swh[:, 0], swh[:, 1]
        rel = pipe.relevance_of(person_ids)
        table = memory.table
        # the people posed before, batched from the memory's table (one index per field); a person
        # whose last run found nobody is as unknown as one never posed
        known = slots >= 0
        rows = np.flatnonzero(known & ~table.empty[slots]) if table is not None else np.zeros(0, np.int64)
        if len(rows) < n:  # someone is unknown: priors first, the known rows written over them
            default_produced = getattr(module, "produced_mask", None)
            produced = (
                np.ones((n, k), bool)
                if default_produced is None
                else np.repeat(default_produced[None], n, axis=0)
            )
            s_hat = np.full((n, k), pp.prior_confidence)
            held_var = np.full((n, k), np.inf)
            own_var = np.full((n, k), np.inf)  # valued in accuracy: an unknown pose has no credit
            carry = np.zeros((n, k))
        # expected gain = P(the run finds the person) x information (docs/rewards.md)
        success = np.where(known, table.success_rate[slots], 1.0) if table is not None else np.ones(n)
        if len(rows):
            assert table is not None
            s = slots[rows]
            drift_var = self._drift_var(
                ctx, [person_ids[row] for row in rows.tolist()], t - table.t_last[s], stage
            )
            grow = stage.carry_var(idx[rows], s, drift_var)
            if cfg.variant == "heedful" and (stage.learns_drift or pp.learn_drift):
                # as its own runs show it, per keypoint group: (rows, K)
                grow = grow[:, None] * self._parts[stage.name].drift.per_keypoint()[None, :]
            else:
                grow = np.broadcast_to(grow[:, None], (len(rows), k))
            own = table.sigma_last[s] ** 2
            held = own + grow
            conf = memory.confidence_at(s, t, pp.confidence_eps, cfg.horizon_s)
            if len(rows) == n:  # everyone known (the usual frame): the batches are the arrays
                produced, s_hat, held_var, own_var, carry = table.produced[s], conf, held, own, grow
            else:
                produced[rows], s_hat[rows], held_var[rows] = table.produced[s], conf, held
                own_var[rows], carry[rows] = own, grow
        base = pose_rewards.sigma_base(layout.sigma_array, w, h)
        box_ent = pose_rewards.box_entropy(w, h, sw, sh)
        if cfg.variant == "paper":
            sigma = pose_rewards.keypoint_sigma(s_hat, base)
            return pose_rewards.gain_paper(box_ent, sigma, produced, rel)
        sigma = pose_rewards.keypoint_sigma(s_hat, base, pp.sigma_floor_px, pp.sigma_floor_fraction)
        if cfg.pose_value == "accuracy":  # person-frames of keypoint-AP credit (docs/rewards.md)
            weight = np.where(produced, s_hat, 0.0)  # how likely the reference holds each keypoint
            loss = acc_rewards.pose_loss(own_var, carry, sigma * sigma, base, weight)  # COCO's OKS thresholds
            share = 1.0 / max(len(pipe.person_index()), 1) if cfg.credit_share == "metric" else 1.0
            if horizon is None:
                horizon = self._pose_horizon(self._pose_age(ctx, slots, stage), stage)
            return success * rel * share * horizon * loss
        return success * pose_rewards.gain_heedful(held_var, sigma, box_ent, produced, rel)

    def _drift_var(
        self, ctx: FrameContext, ids: list[int], age_s: np.ndarray, stage: PoseStage
    ) -> np.ndarray:
        """(n,) the articulation drift's variance, per unit of box area, that the carried poses of
        the people ``ids`` (posed ``age_s`` seconds ago) gathered since their runs. ``pose.drift_clock``
        "time": the drift of each person's motion status on this frame, times the seconds since;
        "change" (heedful): the still drift over the seconds since, plus the moving drift's excess
        over the seconds of typical movement their patch showed since (:class:`ChangeClock`; a
        person whose clock at the run is unknown falls back to "time")."""
        pp = self.pipe.config.pose
        age_s = np.maximum(age_s, 0.0)
        by_time = pose_rewards.status_drift_var(ctx.moving, ids, pp.drift_moving, pp.drift_still, age_s)
        if pp.drift_clock != "change" or self.pipe.config.variant != "heedful" or not ids:
            return by_time
        at_run = self._parts[stage.name].change_at_run
        then = np.array([at_run.get(tid, np.nan) for tid in ids])
        moved = np.maximum(self.change_clock.read(ids) - then, 0.0)
        still = pp.drift_still * pp.drift_still
        by_change = still * age_s + max(pp.drift_moving * pp.drift_moving - still, 0.0) * moved
        return np.where(np.isfinite(then), by_change, by_time)

    def _advance_change(self, ctx: FrameContext) -> None:
        """Once a frame (pose.drift_clock "change"): each track's :class:`ChangeClock` by its
        patch's change ratio on this frame (the scene analysis's, of the previous frame's tracks)."""
        if self._change_t == ctx.t or self.pipe.config.pose.drift_clock != "change":
            return
        self._change_t = ctx.t
        ids = list(ctx.moving)
        cr = ctx.analysis.patch_cr
        if ctx.dt is None or len(cr) != len(ids):
            return
        alive = set(self.pipe.tracker.ids.tolist())
        self.change_clock.advance(ids, cr, ctx.dt, alive)
        for part in self._parts.values():
            for tid in [tid for tid in part.change_at_run if tid not in alive]:
                del part.change_at_run[tid]

    def _frames(self, seconds: np.ndarray) -> np.ndarray:
        """Seconds as frame periods of the source (its mean frame time; 1 frame while unknown)."""
        period = self.pipe.timebase.mean_dt
        if not (np.isfinite(period) and period > 0):
            return np.ones_like(seconds)
        return seconds / period

    def _pose_horizon(self, age: np.ndarray, stage: PoseStage) -> np.ndarray:
        """(n,) frames each person's pose would be held if not re-posed now: the frames since its
        last run (``age``: :meth:`_pose_age`), or the gap between a person's pose starts learned
        online when longer (at least 1; rewards/accuracy.py: held_value's rule, per person)."""
        held = self._frames(age)
        return np.maximum(np.maximum(held, self._parts[stage.name].gap.frames or 0.0), 1.0)

    def keypoints_submitted(self, stage: PoseStage, targets: list[int], t: float) -> None:
        """A run of keypoint ``stage`` was started on ``targets`` at ``t``: the frames since each
        one's last run are what its horizon learns from (people never run on have none)."""
        part = self._parts[stage.name]
        part.last_start = t
        if self.pipe.config.pose.drift_clock == "change":
            part.change_at_run.update(zip(targets, self.change_clock.read(targets).tolist()))
        table = stage.memory.table
        if table is None:
            return
        slots = stage.memory.slots(targets)
        known = slots >= 0
        if known.any():
            for gap in self._frames(t - table.t_last[slots[known]]).tolist():
                self._parts[stage.name].gap.observe(int(round(gap)))

    def keypoints_residuals(
        self,
        stage: PoseStage,
        squared: np.ndarray,
        drift_var: np.ndarray,
        other_var: np.ndarray,
        keypoint: np.ndarray,
    ) -> None:
        """A run of keypoint ``stage`` on people run on before: its carried keypoints' residuals,
        what the stage's carry scale learns from (used when ``stage.learns_drift`` or
        ``pose.learn_drift``)."""
        self._parts[stage.name].drift.observe(squared, drift_var, other_var, keypoint)

    def keypoints_completed(self, stage: PoseStage, produced: float) -> None:
        """A run of keypoint ``stage`` came back; ``produced`` is the summed keypoint confidence of
        its best person (the number of keypoints the model expects to have located)."""
        part = self._parts[stage.name]
        if part.lam_pending and produced > 0 and stage.name not in self.budgets:
            self._lams[stage.name] = self.pipe.config.lam(stage.name, stage.module.cost.prior_ms, produced)
            part.kp_ref = produced
            part.lam_pending = False

    # -- budget -----------------------------------------------------------------------------
    def account(self, ctx: FrameContext, charged_ms: dict[str, float]) -> None:
        self._advance_change(ctx)  # on a frame no keypoint stage was decided on too
        if ctx.dt is None:
            return
        pipe = self.pipe
        if isinstance(self.device_budget, BudgetController):
            self.device_price = self.device_budget.update(
                ctx.dt, float(sum(charged_ms.values())), priced_out(ctx.decisions.values())
            )
        elif self.device_budget is not None:  # a price shared with other streams
            self.device_price = self.device_budget.update(ctx.dt, float(sum(charged_ms.values())))
        for name, ctrl in self.budgets.items():
            spec = pipe.config.budget[name]
            if spec.share is not None:
                module = pipe.detector if name == "detector" else pipe.pose
                if module is None:
                    continue
                count = 1 if name == "detector" else max(len(pipe.person_index()), 1)
                ctrl.target_ms_per_s = spec.share * module.cost_ms * count / max(pipe.timebase.mean_dt, 1e-6)
            own = [ctx.decisions[name]] if name in ctx.decisions else []
            self._lams[name] = ctrl.update(ctx.dt, charged_ms.get(name, 0.0), priced_out(own))
