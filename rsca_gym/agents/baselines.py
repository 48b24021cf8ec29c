"""Stress-test drivers: random and adversarial steering, with the SB3 ``predict`` interface."""

from __future__ import annotations

import numpy as np

__all__ = ["AdversarialDriver", "RandomDriver"]


class RandomDriver:
    """Uniform random steering in [-1, 1], or bang-bang ±1 with ``bang_bang=True`` (seeded)."""

    def __init__(self, seed: int | None = None, bang_bang: bool = False) -> None:
        self.rng = np.random.default_rng(seed)
        self.bang_bang = bang_bang

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(observation)
        shape = (1,) if obs.ndim <= 1 else (obs.shape[0], 1)  # a dict observation counts as one
        if self.bang_bang:
            a = self.rng.choice([-1.0, 1.0], size=shape)
        else:
            a = self.rng.uniform(-1.0, 1.0, size=shape)
        return a.astype(np.float32), state


class AdversarialDriver:
    """Full steering towards the next obstacle's centre (or towards ``edge`` with no obstacle).

    Reads the ``LaneKeepingEnv`` observation: e_y at index 0 (scale 7.1 m), the next obstacle's
    lateral extent at 6-7 (scale 8 m) and its presence flag at 9. ``edge`` is +1 (left/upper
    road edge) or -1 (right/lower).
    """

    def __init__(self, edge: float = 1.0) -> None:
        if edge not in (1.0, -1.0, 1, -1):
            raise ValueError(f"edge must be +1 or -1, got {edge!r}")
        self.edge = float(edge)

    def _one(self, o: np.ndarray) -> float:
        if o[9] > 0.5:
            target = 0.5 * (o[6] + o[7]) * 8.0
            return 1.0 if target > o[0] * 7.1 else -1.0
        return self.edge

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim == 1:
            return np.array([self._one(obs)], dtype=np.float32), state
        return np.array([[self._one(o)] for o in obs], dtype=np.float32), state
