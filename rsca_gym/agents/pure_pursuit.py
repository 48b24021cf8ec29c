"""Pure Pursuit tracking the road's centre line (Woods 2013), as the paper's operating controller."""

from __future__ import annotations

import math

import numpy as np

from rsca_gym.constraints import LaneConstraints
from rsca_gym.model import VehicleParams

__all__ = ["PurePursuit", "pure_pursuit_steering"]


def pure_pursuit_steering(
    e_y: float, e_psi: float, vx: float, kappa: float, lookahead_time: float, wheelbase: float
) -> float:
    """Steering angle (rad) that aims at the centre-line point ``vx * lookahead_time`` ahead.

    In road coordinates the target is ``(L_d, kappa L_d^2 / 2)``; seen from the car at lateral
    offset ``e_y`` with heading error ``e_psi``, it lies at angle
    ``alpha = atan2(kappa L_d^2/2 - e_y, L_d) - e_psi`` and distance ``l``; the pursuit law is
    ``delta = atan(2 L sin(alpha) / l)`` with wheelbase L.
    """
    L_d = max(vx * lookahead_time, 1e-3)
    y_t = 0.5 * kappa * L_d * L_d - e_y
    alpha = math.atan2(y_t, L_d) - e_psi
    dist = math.hypot(L_d, y_t)
    return math.atan(2.0 * wheelbase * math.sin(alpha) / dist)


class PurePursuit:
    """Pure Pursuit on ``LaneKeepingEnv`` observations; it ignores obstacles (it drives into them).

    ``predict(observation, state=None, episode_start=None, deterministic=True) -> (action, state)``
    as in stable-baselines3: observations ``(obs_dim,)`` or ``(n_envs, obs_dim)``, actions the
    steering fraction of delta_max in [-1, 1].
    """

    def __init__(
        self,
        lookahead_time: float = 0.5,
        params: VehicleParams = VehicleParams(),
        constraints: LaneConstraints = LaneConstraints(),
    ) -> None:
        if not (math.isfinite(lookahead_time) and lookahead_time > 0):
            raise ValueError(f"lookahead_time must be > 0 seconds, got {lookahead_time!r}")
        self.lookahead_time = lookahead_time
        self.wheelbase = params.wheelbase
        self.c = constraints

    def steering(self, obs: np.ndarray) -> float:
        """Steering angle (rad) for one observation (layout documented in ``LaneKeepingEnv``)."""
        e_y = float(obs[0]) * self.c.edge_limit
        e_psi = float(obs[2]) * self.c.max_heading_error
        vx = float(obs[4]) * 20.0
        kappa = float(obs[10]) / 500.0 if obs.shape[0] > 10 else 0.0
        return pure_pursuit_steering(e_y, e_psi, vx, kappa, self.lookahead_time, self.wheelbase)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs[None, :] if single else obs
        a = np.array([[self.steering(o) / self.c.max_steering] for o in batch], dtype=np.float32)
        a = np.clip(a, -1.0, 1.0)
        return (a[0] if single else a), state
