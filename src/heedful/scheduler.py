"""The module selector (paper Eq. "selector") and the budget controller that sets lambda.

Eq. "selector": pi*[k] = argmax_a sum_j a_j rho_j s.t. a_j >= G1_j. With independent rewards
this decomposes: module j runs iff rho_j > 0 or G1_j = 1 (:func:`decide`). The same rule per
target (one pose crop per person) is :func:`decide_targets`, and :func:`cap_targets` keeps the
best of them when a run may hold only so many; :func:`select_within_budget` is the
budget-constrained variant for several modules on one device. None of them touch the rewards.

:class:`BudgetController` replaces a fixed lambda by one adjusted online so that a module's
compute meets a target in ms of module time per second of video (docs/budget.md).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class Decision:
    """One module's decision on one frame; ``per_target`` holds per-person terms when used."""

    module: str
    g1: bool
    g1_reason: str
    gain: float
    cost_ms: float
    lam: float
    reward: float
    run: bool
    per_target: dict[int, dict] = field(default_factory=dict)
    terms: dict[str, float] = field(default_factory=dict)  # the gain's parts, e.g. tracks / discovery

    def to_dict(self) -> dict:
        out = {
            "g1": self.g1,
            "g1_reason": self.g1_reason,
            "gain": self.gain,
            "cost_ms": self.cost_ms,
            "lambda": self.lam,
            "reward": self.reward,
            "run": self.run,
        }
        if self.terms:
            out["terms"] = self.terms
        if self.per_target:
            out["targets"] = {str(k): v for k, v in self.per_target.items()}
        return out

    def to_compact_dict(self) -> dict:
        """Run or not, and why: the hard trigger that fired, else the priced verdict (``--log
        compact``, the default; :meth:`to_dict` is ``--log full``'s)."""
        if self.g1_reason:
            why = self.g1_reason
        elif self.lam > 0:
            why = "worth its cost" if self.run else "not worth its cost"
        else:  # a schedule without prices (a baseline) that did not run the module
            why = ""
        return {"run": self.run, "why": why}


def priced_out(decisions: Iterable[Decision]) -> bool:
    """Whether the price alone declined a run among ``decisions`` (one frame's): a module, or a
    target of one, not run although its gain was positive and did not beat its price, so that a
    lower price would have bought it. A run the policy wanted but could not start (in flight, or
    past the targets one run may hold) is not declined by the price."""
    for d in decisions:
        if d.per_target:
            if any(not v["run"] and v["gain"] > 0 and v["reward"] <= 0 for v in d.per_target.values()):
                return True
        elif not d.run and d.gain > 0 and d.reward <= 0:
            return True
    return False


def decide(reward: float, g1: bool) -> bool:
    """Run iff the reward is positive or the hard trigger fired."""
    return bool(g1 or reward > 0)


def decide_targets(gains: np.ndarray, cost_ms: np.ndarray, lam: float, g1: np.ndarray) -> np.ndarray:
    """Per-target selection: target s is run iff gain_s - lambda C_s > 0 or G1_s."""
    rewards = np.asarray(gains, float) - lam * np.asarray(cost_ms, float)
    return np.asarray(g1, bool) | (rewards > 0)


def cap_targets(run: np.ndarray, priority: np.ndarray, max_targets: int | None) -> np.ndarray:
    """The chosen targets of ``run`` cut to the ``max_targets`` of highest ``priority`` (ties: the
    first); every chosen one when ``max_targets`` is None or not exceeded."""
    run = np.asarray(run, bool)
    if max_targets is None or int(run.sum()) <= max_targets:
        return run
    chosen = np.flatnonzero(run)
    order = np.argsort(-np.asarray(priority, float)[chosen], kind="stable")
    out = np.zeros_like(run)
    out[chosen[order[: max(int(max_targets), 0)]]] = True
    return out


def select_within_budget(decisions: list[Decision], budget_ms: float) -> list[Decision]:
    """Budget-constrained selector for modules sharing one device: hard-triggered modules first,
    then positive-reward modules by reward per ms while the summed cost fits ``budget_ms``."""
    chosen = [d for d in decisions if d.g1]
    used = sum(d.cost_ms for d in chosen)
    optional = sorted(
        (d for d in decisions if not d.g1 and d.reward > 0),
        key=lambda d: d.reward / max(d.cost_ms, 1e-9),
        reverse=True,
    )
    for d in optional:
        if used + d.cost_ms <= budget_ms:
            chosen.append(d)
            used += d.cost_ms
    names = {d.module for d in chosen}
    for d in decisions:
        d.run = d.module in names
    return decisions


@dataclass
class BudgetController:
    """Integral control of log lambda toward a compute target.

    The module's compute rate u (ms per s of video) is an exponential moving average over a
    window of ``window_s`` seconds of video; every frame, log lambda moves by
    ``gain_per_s * dt * min(u / target - 1, max_error)``: too much compute raises the price, too
    little lowers it, and at equilibrium the mean rate is the target. Working in log space keeps lambda positive and the step relative, so the loop is stable
    for lambdas of any magnitude (a detector's fraction of a nat per ms or a pose model's tens).
    """

    target_ms_per_s: float
    lam: float
    gain_per_s: float = 6.0  # docs/budget.md, "The controller's gain"
    window_s: float = 1.0
    lam_min: float = 1e-6
    lam_max: float = 1e6
    max_error: float = 4.0
    rate: float = float("nan")
    saturated_s: float = 0.0  # seconds since a run was last declined by the price
    # a budget that is a ceiling (BudgetSpec.spend "up-to"): lambda never falls below its start
    ceiling: bool = False

    def __post_init__(self) -> None:
        if not self.target_ms_per_s > 0:
            raise ValueError(f"budget target must be > 0 ms per second, got {self.target_ms_per_s}")
        if not self.lam > 0:
            raise ValueError(f"BudgetController.lam must be > 0, got {self.lam}")
        if self.ceiling:
            self.lam_min = self.lam

    def update(self, dt: float, ms_used: float, priced_out: bool = True) -> float:
        """Account ``ms_used`` spent on a frame lasting ``dt`` s; returns the new lambda.
        ``priced_out``: some run on this frame was declined by the price alone (a lower price
        would have bought it). When none was for a whole rate window (``window_s``), the modules
        are saturated and an under-spend does not lower the price: lowering it could buy nothing
        more (anti-windup, docs/budget.md "Anti-windup")."""
        if dt <= 0:
            return self.lam
        inst = min(ms_used / dt, 1e300)  # a step below float resolution must not make the rate inf
        if not np.isfinite(self.rate):
            # the prior: on budget. Starting from the first frame's own rate (a first frame runs
            # every module: 97 ms in 33 ms is ~2900 ms/s) threw the price up by orders of magnitude
            # at start-up, and a short clip ended before it came back (seated-webcam: 104 ms/s
            # spent of a 250 ms/s device budget)
            self.rate = self.target_ms_per_s
        a = min(dt / self.window_s, 1.0)
        self.rate += a * (inst - self.rate)
        # the relative error, not its log: the integral then holds the *mean* rate at the target.
        # With log(u / target), the controller held the geometric mean there, and as lumpy runs
        # make the rate swing the arithmetic mean (what a budget means) overshot it: 316 ms/s for
        # a 250 ms/s device budget on one-by-one-person. Capped above so that one burst cannot
        # throw lambda off by orders of magnitude.
        error = min(self.rate / self.target_ms_per_s - 1.0, self.max_error)
        self.saturated_s = 0.0 if priced_out else self.saturated_s + dt
        if error < 0 and self.saturated_s >= self.window_s:
            return self.lam
        # clipped in log space: a long step (a stream gap) must not overflow exp
        log_lam = np.log(self.lam) + self.gain_per_s * dt * error
        self.lam = float(np.exp(np.clip(log_lam, np.log(self.lam_min), np.log(self.lam_max))))
        return self.lam


class DevicePrice(Protocol):
    """What a policy prices device time by: ``update(dt, ms)`` accounts a frame's compute and
    returns the price (a :class:`BudgetController`'s lambda, or a shared budget's)."""

    def update(self, dt: float, ms_used: float) -> float: ...


# the unit of value on a shared device: a frame of accuracy of a 30 FPS stream (the gains of each
# stream are weighted by its frame period over this, policy.HeedfulPolicy._value_scale); any
# constant would do, as the shared controller sets the price: this one keeps a 30 FPS stream's
# gains as they are alone
SHARED_REFERENCE_PERIOD_S = 1.0 / 30.0


class SharedBudget:
    """One price on device time for several streams that share one device (docs/scale.md).

    A :class:`BudgetController` on the compute of every stream together, toward one total target:
    each stream's policy charges what it started through its :meth:`member` (the interface of a
    controller: ``update(dt, ms) -> price``) and reads the one price back, so that at any moment
    the runs chosen on every stream are those whose gain per device-ms beats the same price,
    whichever stream and module they belong to: device time goes where it buys the most
    accuracy. The streams' frames interleave, so the controller steps on the device's own clock:
    :meth:`advance`, called by a driver at each frame of any stream (the simulated clock), or,
    given ``clock`` (live, each stream in its own thread), by every member's update at
    ``clock()`` seconds."""

    def __init__(
        self,
        target_ms_per_s: float,
        clock: Callable[[], float] | None = None,
        ceiling: bool = False,
        **controller: float,
    ) -> None:
        self.controller = BudgetController(
            target_ms_per_s=target_ms_per_s, lam=1.0, ceiling=ceiling, **controller
        )
        self.clock = clock
        self._pending = 0.0
        self._t: float | None = None
        self._lock = threading.Lock()  # members update from the streams' threads

    @property
    def price(self) -> float:
        return self.controller.lam

    def advance(self, t: float) -> None:
        """The device's clock reached ``t`` s: account what the streams started since the last step."""
        with self._lock:
            self._advance(t)

    def _advance(self, t: float) -> None:
        if self._t is None:
            self._t = t
        elif t > self._t:
            self.controller.update(t - self._t, self._pending)
            self._pending, self._t = 0.0, t

    def charge(self, ms_used: float) -> float:
        """A stream started ``ms_used`` of runs; the price, stepped first when live."""
        with self._lock:
            self._pending += float(ms_used)
            if self.clock is not None:
                self._advance(self.clock())
            return self.controller.lam

    def member(self) -> _SharedMember:
        """A stream's view of the shared price, in place of its own controller."""
        return _SharedMember(self)


@dataclass
class _SharedMember:
    shared: SharedBudget

    def update(self, dt: float, ms_used: float) -> float:
        """Charge ``ms_used`` to the shared budget; the price is the one the device's clock set."""
        return self.shared.charge(ms_used)
