"""The reward of a module: information gain minus priced cost (paper Eq. "reward", III-B)."""

from __future__ import annotations


def reward(gain_nats: float, lam_nats_per_ms: float, cost_ms: float) -> float:
    """rho = G - lambda C, with G in nats, lambda in nats per ms and C in ms."""
    return float(gain_nats - lam_nats_per_ms * cost_ms)
