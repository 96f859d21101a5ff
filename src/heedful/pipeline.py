"""The scheduling loop: one :meth:`Pipeline.step` per frame.

Per frame (paper Fig. 1): scene analysis on the previous frame's tracks -> tracker predict
(process noise scaled by motion) -> relevance -> detector reward and decision -> detector run and
track update -> pose reward and decision (after the detector, so a person found on this frame
is posed on it) -> pose run on the selected people -> carried poses for the rest -> budget
update -> a :class:`FrameRecord` saying what ran and why.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from heedful.config import Config
from heedful.modules.base import DetectorModule, PoseModule
from heedful.rewards import detection as det_rewards
from heedful.rewards import pose as pose_rewards
from heedful.rewards.common import reward
from heedful.scene.regions import SceneAnalyzer
from heedful.scene.relevance import RelevanceModel, SceneState, UniformRelevance
from heedful.scheduler import BudgetController, Decision, decide, decide_targets
from heedful.timebase import TimeBase
from heedful.tracking import kalman
from heedful.tracking.pose_memory import PoseMemory
from heedful.tracking.tracker import Tracker
from heedful.types import Frame, Poses


@dataclass
class FrameRecord:
    """What happened on one frame; :meth:`to_dict` is the line written to frames.jsonl."""

    index: int
    t: float
    ran: list[str]
    decisions: dict[str, Decision]
    tracks: list[dict]
    poses: Poses | None
    scheduler_ms: float
    module_ms: dict[str, float] = field(default_factory=dict)
    pose_targets: list[int] = field(default_factory=list)
    scene: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        poses = []
        if self.poses is not None:
            for i in range(len(self.poses)):
                kp = np.concatenate([self.poses.xy[i], self.poses.confidence[i][:, None]], axis=1)
                poses.append(
                    {
                        "track_id": int(self.poses.track_id[i]),
                        "layout": self.poses.layout.name,
                        "keypoints": np.round(kp, 2).tolist(),
                        "estimated": bool(self.poses.estimated[i]),
                    }
                )
        return {
            "index": self.index,
            "t": self.t,
            "ran": self.ran,
            "decisions": {k: d.to_dict() for k, d in self.decisions.items()},
            "tracks": self.tracks,
            "poses": poses,
            "pose_targets": self.pose_targets,
            "scheduler_ms": self.scheduler_ms,
            "module_ms": self.module_ms,
            "scene": self.scene,
        }


class Pipeline:
    """Schedules a detector and (optionally) a pose module over a stream of frames."""

    def __init__(
        self,
        detector: DetectorModule,
        pose: PoseModule | None = None,
        config: Config | None = None,
        relevance: RelevanceModel | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.config = config or Config()
        self.detector = detector
        self.pose = pose
        self.relevance_model: RelevanceModel = relevance or UniformRelevance()
        self.clock = clock
        self.tracker = Tracker(self.config.tracker)
        self.scene = SceneAnalyzer(self.config.scene)
        self.memory = PoseMemory()
        self.timebase = TimeBase()
        self.relevance: dict[int, float] = {}
        self.lams = {"detector": self.config.lam("detector", detector.cost.prior_ms)}
        if pose is not None:
            produced = getattr(pose, "produced_mask", None)
            count = pose.layout.num_keypoints if produced is None else int(np.sum(produced))
            self.lams["pose"] = self.config.lam("pose", pose.cost.prior_ms, count)
        # worth-derived pose lambda: re-derived from the keypoints the backend really produces
        self._pose_lambda_pending = pose is not None and "pose" not in self.config.lambdas
        self.budgets = {
            name: BudgetController(target_ms_per_s=spec.ms_per_s or 1.0, lam=self.lams[name])
            for name, spec in self.config.budget.items()
        }
        self._last_det_t: float | None = None
        self._expected_arrivals = 0.0  # unseen arrivals expected since the detector last ran
        self._new_object_info: dict[tuple[int, int], float] = {}  # frame size -> nats of a new object
        self._last_poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._persons_at_last_pose: set[int] = set()

    # -- the loop ---------------------------------------------------------------------------
    def step(self, frame: Frame) -> FrameRecord:
        start = self.clock()
        module_ms: dict[str, float] = {}
        t, dt = self.timebase.advance(frame.t, frame.index)
        prev_ids = self.tracker.ids.copy()
        analysis = self.scene.analyze(frame.image, self.tracker.xyxy)
        moving = dict(zip(prev_ids.tolist(), analysis.moving.tolist()))
        state = self._scene_state(t, analysis.moving)
        if dt is not None and len(self.tracker):
            m = self.config.motion
            self.tracker.predict(dt, np.where(analysis.moving, m.moving_scale, m.still_scale))
        else:
            self.tracker.observed[:] = False
        rel = np.clip(np.asarray(self.relevance_model.relevance(state), float).reshape(-1), 0.0, 1.0)
        self.relevance = dict(zip(prev_ids.tolist(), rel.tolist())) if len(rel) == len(prev_ids) else {}

        decisions: dict[str, Decision] = {}
        det = self._detector_decision(frame, analysis, dt)
        decisions["detector"] = det
        died: list[int] = []
        born: list[int] = []
        if det.run:
            t_run = self.clock()
            detections = self.detector(frame)
            module_ms["detector"] = (self.clock() - t_run) * 1000.0
            result = self.tracker.update(detections, t, (frame.height, frame.width))
            died, born = result.died, result.born
            self._last_det_t = t
            self._expected_arrivals = 0.0
        else:
            died = self.tracker.drop_outside((frame.height, frame.width))
        for tid in born:
            self.relevance[tid] = self.config.detection.new_object_relevance

        poses = None
        targets: list[int] = []
        if self.pose is not None:
            pose_dec, targets = self._pose_decision(t, moving, born, died)
            decisions["pose"] = pose_dec
            poses, ms = self._run_pose(frame, t, targets)
            if targets:
                module_ms["pose"] = ms
        self.memory.prune(self.tracker.ids)
        self._update_budgets(dt, self._charged_ms(module_ms, len(targets)), frame)
        ran: list[str] = [name for name in ("detector", "pose") if name in module_ms]
        sched_ms = (self.clock() - start) * 1000.0 - sum(module_ms.values())
        return FrameRecord(
            index=frame.index,
            t=t,
            ran=ran,
            decisions=decisions,
            tracks=self._track_dicts(),
            poses=poses,
            scheduler_ms=sched_ms,
            module_ms=module_ms,
            pose_targets=targets,
            scene={"bg_cr": analysis.bg_cr, "bg_hist": analysis.bg_hist, "bg_changed": analysis.bg_changed},
        )

    # -- detector ---------------------------------------------------------------------------
    def _detector_decision(self, frame: Frame, analysis, dt: float | None) -> Decision:  # type: ignore[no-untyped-def]
        cfg, tr = self.config, self.tracker
        g1, why = (
            (True, "first frame") if analysis.first else (bool(analysis.bg_changed), "background change")
        )
        rel = np.array([self.relevance.get(int(i), 1.0) for i in tr.ids])
        _, hph, r = kalman.project(tr.mean, tr.prior_cov, cfg.tracker.kalman)
        terms: dict[str, float] = {}
        if cfg.variant == "paper":
            terms["tracks"] = float(det_rewards.gain_paper(hph, r, rel).sum())
        else:  # weighted by the chance the track is real: its last detection score (docs/rewards.md)
            terms["tracks"] = float(det_rewards.gain_mutual_information(hph, r, rel * tr.score).sum())
            terms["discovery"] = self._discovery_gain(frame, analysis, dt)
        gain = sum(terms.values())
        cost = self.detector.cost_ms
        lam = self.lams["detector"]
        rho = reward(gain, lam, cost)
        return Decision("detector", g1, why if g1 else "", gain, cost, lam, rho, decide(rho, g1), terms=terms)

    def _discovery_gain(self, frame: Frame, analysis, dt: float | None) -> float:  # type: ignore[no-untyped-def]
        p = self.config.detection
        if dt is not None:
            rate = det_rewards.arrival_rate(
                analysis.bg_cr, p.discovery_rate_hz, p.change_rate_hz, p.reference_cr
            )
            self._expected_arrivals += rate * dt
        info = self._new_object_info.get((frame.width, frame.height))
        if info is None:  # depends on the frame size only: computed once per size
            frac = p.typical_box_fraction
            box = np.array([[0.0, 0.0, frac * frame.width, frac * frame.height, 0, 0, 0, 0]])
            r_typ = kalman.measurement_noise(box, self.config.tracker.kalman)[0]
            info = det_rewards.new_object_information(frame.width, frame.height, r_typ)
            self._new_object_info[(frame.width, frame.height)] = info
        return det_rewards.discovery_gain(self._expected_arrivals, info, p.new_object_relevance)

    # -- pose -------------------------------------------------------------------------------
    def _person_index(self) -> np.ndarray:
        return np.flatnonzero(self.tracker.class_name == self.config.pose.person_class)

    def _pose_decision(
        self, t: float, moving: dict[int, bool], born: list[int], died: list[int]
    ) -> tuple[Decision, list[int]]:
        assert self.pose is not None
        cfg, tr = self.config, self.tracker
        idx = self._person_index()
        ids = tr.ids[idx]
        persons = set(ids.tolist())
        gains = self._pose_gains(t, idx, moving)
        new = np.array([int(i) not in self.memory for i in ids], dtype=bool)
        left = bool(self._persons_at_last_pose - persons) and any(
            tid in self._persons_at_last_pose for tid in died
        )
        cost = self.pose.cost_ms
        lam = self.lams["pose"]
        if cfg.pose_mode == "frame":
            g1 = bool(new.any() or left)
            why = "person entered" if new.any() else ("person left" if left else "")
            gain = float(gains.sum())
            total_cost = cost * len(ids)
            rho = reward(gain, lam, total_cost)
            run = decide(rho, g1) and len(ids) > 0
            chosen = ids.tolist() if run else []
        else:
            sel = decide_targets(gains, np.full(len(ids), cost), lam, new)
            chosen = ids[sel].tolist()
            g1 = bool(new.any())
            why = "person entered" if g1 else ""
            gain = float(gains.sum())
            total_cost = cost * max(len(chosen), 1)
            # the frame's reward: the summed reward of the people chosen, else the best one's
            per_reward = gains - lam * cost
            rho = float(per_reward[sel].sum()) if chosen else float(per_reward.max(initial=-lam * cost))
            run = bool(chosen)
        per = {
            int(tid): {
                "gain": float(g),
                "reward": float(g - lam * cost),
                "g1": bool(n),
                "run": int(tid) in chosen,
            }
            for tid, g, n in zip(ids, gains, new)
        }
        if chosen:
            self._persons_at_last_pose = persons
        return Decision("pose", g1, why, gain, total_cost, lam, rho, run, per), chosen

    def _pose_gains(self, t: float, idx: np.ndarray, moving: dict[int, bool]) -> np.ndarray:
        assert self.pose is not None
        cfg, tr, pp = self.config, self.tracker, self.config.pose
        n = len(idx)
        if not n:
            return np.zeros(0)
        layout = self.pose.layout
        k = layout.num_keypoints
        mean, prior = tr.mean[idx], tr.prior_cov[idx]
        w, h = np.maximum(mean[:, 2], 1.0), np.maximum(mean[:, 3], 1.0)
        sw, sh = np.sqrt(prior[:, 2, 2]), np.sqrt(prior[:, 3, 3])
        rel = np.array([self.relevance.get(int(i), 1.0) for i in tr.ids[idx]])
        default_produced = getattr(self.pose, "produced_mask", None)
        produced = np.ones((n, k), bool) if default_produced is None else np.tile(default_produced, (n, 1))
        s_hat = np.full((n, k), pp.prior_confidence)
        held_var = np.full((n, k), np.inf)
        # the people posed before: their memos, batched (one array op per term, not per person)
        person_ids = tr.ids[idx].tolist()
        memos = [self.memory.get(tid) for tid in person_ids]
        have = [row for row, memo in enumerate(memos) if memo is not None]
        if have:
            rows = np.array(have)
            held = [memos[row] for row in have]
            produced[rows] = np.stack([memo.produced for memo in held])  # type: ignore[union-attr]
            s_hat[rows] = self.memory.extrapolated_confidence(held, t, pp.confidence_eps)  # type: ignore[arg-type]
            t_last = np.array([memo.t_last for memo in held])  # type: ignore[union-attr]
            tau = np.maximum(t - t_last, 0.0)
            drift = np.array(
                [pp.drift_moving if moving.get(person_ids[row], True) else pp.drift_still for row in have]
            )
            scale = np.sqrt(w[rows] * h[rows])
            box_var = 0.5 * (tr.cov[idx[rows], 0, 0] + tr.cov[idx[rows], 1, 1])
            held_var[rows] = pose_rewards.held_variance(
                np.stack([memo.sigma_last for memo in held]),  # type: ignore[union-attr]
                box_var - np.array([memo.box_var_at_run for memo in held]),  # type: ignore[union-attr]
                (drift * scale) ** 2 * tau,
            )
        base = pose_rewards.sigma_base(layout.sigma_array, w, h)
        box_ent = pose_rewards.box_entropy(w, h, sw, sh)
        if cfg.variant == "paper":
            sigma = pose_rewards.keypoint_sigma(s_hat, base)
            return pose_rewards.gain_paper(box_ent, sigma, produced, rel)
        sigma = pose_rewards.keypoint_sigma(s_hat, base, pp.sigma_floor_px)
        return pose_rewards.gain_heedful(held_var, sigma, box_ent, produced, rel)

    def _run_pose(self, frame: Frame, t: float, targets: list[int]) -> tuple[Poses, float]:
        assert self.pose is not None
        tr, pp = self.tracker, self.config.pose
        ms = 0.0
        fresh: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        xyxy = tr.xyxy  # computed once: the property converts every track's state
        row_of = {tid: row for row, tid in enumerate(tr.ids.tolist())}
        if targets:
            rows = np.array([row_of[tid] for tid in targets])
            boxes = xyxy[rows]
            t_run = self.clock()
            out = self.pose(frame, boxes, np.array(targets))
            ms = (self.clock() - t_run) * 1000.0
            w, h = np.maximum(tr.mean[rows, 2], 1.0), np.maximum(tr.mean[rows, 3], 1.0)
            base = pose_rewards.sigma_base(self.pose.layout.sigma_array, w, h)
            s = np.clip(out.confidence, pp.confidence_eps, 1 - pp.confidence_eps)
            floor = pp.sigma_floor_px if self.config.variant == "heedful" else 0.0
            sigmas = pose_rewards.keypoint_sigma(s, base, floor)
            box_vars = (0.5 * (tr.cov[rows, 0, 0] + tr.cov[rows, 1, 1])).tolist()
            for i, tid in enumerate(targets):
                conf = out.confidence[i]
                self.memory.record(tid, out.xy[i], conf, boxes[i], t, sigmas[i], box_vars[i])
                fresh[tid] = (out.xy[i], conf)
            produced = int((out.confidence > 0).sum(axis=1).max(initial=0))
            if self._pose_lambda_pending and produced and "pose" not in self.budgets:
                self.lams["pose"] = self.config.lam("pose", self.pose.cost.prior_ms, produced)
                self._pose_lambda_pending = False
        idx = self._person_index()
        person_ids = tr.ids[idx].tolist()
        carried = [tid for tid in person_ids if tid not in fresh and tid in self.memory]
        if carried:  # poses of the people not run on, carried with their boxes in one batch
            c_xy, c_conf = self.memory.estimate_many(
                carried, xyxy[[row_of[tid] for tid in carried]], t, pp.confidence_eps
            )
            carried_poses = {tid: (c_xy[i], c_conf[i]) for i, tid in enumerate(carried)}
        else:
            carried_poses = {}
        ids = [tid for tid in person_ids if tid in fresh or tid in carried_poses]
        layout = self.pose.layout
        if not ids:
            return Poses.empty(layout), ms
        pairs = [fresh[tid] if tid in fresh else carried_poses[tid] for tid in ids]
        xy = np.stack([p[0] for p in pairs])
        conf = np.stack([p[1] for p in pairs])
        est = np.array([tid not in fresh for tid in ids])
        boxes = xyxy[[row_of[tid] for tid in ids]]
        poses = Poses(xy, conf, layout, boxes, np.array(ids), est)
        self._last_poses = {tid: (poses.xy[i], poses.confidence[i]) for i, tid in enumerate(ids)}
        return poses, ms

    # -- budget, state, records ----------------------------------------------------------------
    def _charged_ms(self, module_ms: dict[str, float], pose_crops: int) -> dict[str, float]:
        """Compute charged to the budgets: a module whose cost is fixed (simulated or profiled,
        ``cost.fixed``) is charged that cost per run (per crop for pose), as its reward prices it;
        any other module its measured time."""
        charged = dict(module_ms)
        for name, module, count in (("detector", self.detector, 1), ("pose", self.pose, pose_crops)):
            cost = getattr(module, "cost", None)
            if name in charged and cost is not None and cost.fixed:
                charged[name] = float(module.cost_ms) * count  # type: ignore[union-attr]
        return charged

    def _update_budgets(self, dt: float | None, module_ms: dict[str, float], frame: Frame) -> None:
        if dt is None:
            return
        for name, ctrl in self.budgets.items():
            spec = self.config.budget[name]
            if spec.share is not None:
                module = self.detector if name == "detector" else self.pose
                if module is None:
                    continue
                count = 1 if name == "detector" else max(len(self._person_index()), 1)
                ctrl.target_ms_per_s = spec.share * module.cost_ms * count / max(self.timebase.mean_dt, 1e-6)
            self.lams[name] = ctrl.update(dt, module_ms.get(name, 0.0))

    def _scene_state(self, t: float, moving: np.ndarray) -> SceneState:
        tr = self.tracker
        return SceneState(
            t=t,
            track_ids=tr.ids.copy(),
            xyxy=tr.xyxy.copy(),
            class_name=tr.class_name.copy(),
            moving=np.asarray(moving, bool),
            poses=dict(self._last_poses),
            layout_name=None if self.pose is None else self.pose.layout.name,
        )

    def _track_dicts(self) -> list[dict]:
        tr = self.tracker
        if not len(tr):
            return []
        ent = kalman.entropy(tr.cov).tolist()
        boxes = np.round(tr.xyxy, 2).tolist()
        return [
            {
                "id": tid,
                "xyxy": box,
                "class": str(name),
                "class_id": cid,
                "score": round(score, 4),
                "relevance": round(float(self.relevance.get(tid, 1.0)), 4),
                "observed": observed,
                "entropy": round(e, 3),
            }
            for tid, box, name, cid, score, observed, e in zip(
                tr.ids.tolist(),
                boxes,
                tr.class_name,
                tr.class_id.tolist(),
                tr.score.tolist(),
                tr.observed.tolist(),
                ent,
            )  # fmt: skip
        ]
