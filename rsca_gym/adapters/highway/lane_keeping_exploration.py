"""Exploration drivers for ``lane-keeping-v0`` (unshielded, SB3 ``predict`` interface): the
adapter's own (``ExplorationPolicy``, which ``estimate_disturbance_box`` measures D with), and
``CornerExploration``, which drives to the corners of X where the proven bound's maxima lie (the
cross-check of ``lane_keeping_proof``: ``scripts/prove_boxes.py``, ``tests/test_proven_box.py``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np

if TYPE_CHECKING:
    from .lane_keeping import HighwayLaneKeepingAdapter

__all__ = ["CornerExploration", "ExplorationPolicy"]


def _tracking(ad: HighwayLaneKeepingAdapter, e: np.ndarray) -> float:
    """The steering (rad, within U) of a linear law driving the state error ``e (4,)`` to zero."""
    um = ad.max_steering
    return float(np.clip(-0.32 * e[0] - 0.12 * e[1] - 2.4 * e[2] - 0.2 * e[3], -um, um))


class ExplorationPolicy:
    """A driver that excites the shield's whole X x U, for ``estimate_disturbance_box``.

    Segments of 20-60 steps alternate between two modes: tracking a lateral target (half the
    time within 5 % of a road edge, where the curvature and the offset path make the mismatch
    largest) with random steering added, and bang-bang steering at the vertices of U held 2-8
    steps (large yaw rates against full counter-steer: what a shield's backup does). A
    centring law takes over as the state nears the edge of X, so the rollouts cover X rather
    than leave it. SB3 ``predict`` interface; reads the true state through the adapter.
    """

    def __init__(self, adapter: HighwayLaneKeepingAdapter, env: gym.Env, seed: int = 0) -> None:
        self.adapter, self.env = adapter, env
        self.rng = np.random.default_rng(seed)
        self._u, self._hold, self._target, self._stay, self._bang = 0.0, 0, 0.0, 0, False

    def predict(self, obs, deterministic: bool = True):
        ad, rng = self.adapter, self.rng
        x = ad.state(self.env)
        um = ad.max_steering
        edge = ad.constraints(self.env).edge_limit
        if self._stay <= 0:
            side = rng.choice([-1.0, 1.0])
            self._target = float(side * (0.95 * edge if rng.random() < 0.5 else rng.uniform(0.0, 0.95 * edge)))
            self._stay, self._bang = int(rng.integers(20, 61)), bool(rng.random() < 0.4)
        self._stay -= 1
        if self._hold <= 0:
            if self._bang:
                self._u, self._hold = float(rng.choice([-um, um])), int(rng.integers(2, 9))
            else:
                self._u = float(rng.uniform(-um, um) if rng.random() < 0.6 else rng.choice([-um, um]))
                self._hold = int(rng.integers(1, 6))
        self._hold -= 1
        limits = np.array([edge, ad.max_lateral_rate, ad.max_heading_error, ad.max_yaw_rate])
        e = x - np.array([self._target, 0.0, 0.0, 0.0])
        track = _tracking(ad, e)
        if self._bang:
            centre = _tracking(ad, x)
            w = float(np.clip(5.0 * (np.max(np.abs(x) / limits) - 0.75), 0.0, 1.0))
            u = (1.0 - w) * self._u + w * centre
        else:
            scale = np.array([1.5, 0.8 * ad.max_lateral_rate, 0.8 * ad.max_heading_error, 0.8 * ad.max_yaw_rate])
            w = float(np.clip(np.max(np.abs(e) / scale), 0.0, 1.0))  # random steering only near the target
            u = (1.0 - w) * (0.5 * self._u + 0.5 * track) + w * track
        return ad.to_action(np.array([u])), None


class CornerExploration:
    """A driver for the corners of X the proof's maxima lie at (the road's edge with the heading
    error at its cap, ``lane_keeping_proof``'s argmax), which ``ExplorationPolicy`` leaves alone
    (its centring law takes over near X's edge).

    Segments of 10-40 steps, each tracking a state at 98 % of a road edge with the heading error
    at 95 % of its cap (a side at random, heading outwards three times in four, as at the maxima);
    once within 0.3 m and 0.03 rad of it, the steering is uniform across U. Unshielded, it leaves X
    and the road at times (``collect_transitions`` keeps only the steps that start inside X).
    """

    def __init__(self, adapter: HighwayLaneKeepingAdapter, env: gym.Env, seed: int = 0) -> None:
        self.adapter, self.env = adapter, env
        self.rng = np.random.default_rng(seed)
        self._left = 0
        self._target = np.zeros(4)

    def predict(self, obs, deterministic: bool = True):
        ad, rng = self.adapter, self.rng
        if self._left <= 0:
            edge = ad.constraints(self.env).edge_limit
            side = float(rng.choice([-1.0, 1.0]))
            sign = side if rng.random() < 0.75 else -side
            self._target = np.array([side * 0.98 * edge, 0.0, sign * 0.95 * ad.max_heading_error, 0.0])
            self._left = int(rng.integers(10, 41))
        self._left -= 1
        e = ad.state(self.env) - self._target
        um = ad.max_steering
        u = float(rng.uniform(-um, um)) if abs(e[0]) < 0.3 and abs(e[2]) < 0.03 else _tracking(ad, e)
        return ad.to_action(np.array([u])), None
