"""Adapter for the built-in ``rsca_gym/LaneKeeping-v0`` (no special case in the wrapper)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ..corridors import _overlaps, lane_corridors
from ..design import DEFAULT_CURVATURE_BOUND, RSCADesign, design_rsca
from ..design_cache import cache_key
from ..obstacles import Occupancy, car_positions, predict_occupancy, refresh_occupancy
from .base import ShieldAdapter, ShieldEpisode

__all__ = ["LaneKeepingAdapter"]


class LaneKeepingAdapter(ShieldAdapter):
    """Reads ``_lane_env(env).shield_spec()`` each episode; designs are memoised by every input
    (the env's model and vehicle, its constraints, the disturbance level, the curvature bound and
    the design options), so one adapter can serve differently configured envs.

    ``curvature_bound`` (1/m) is the design's robustness to road curvature; an episode whose road
    is more curved raises ``ValueError`` (the guarantee would not hold). Extra keyword arguments
    go to ``design_rsca`` (e.g. ``horizon``, ``Q``, ``R``).
    """

    def __init__(self, curvature_bound: float = DEFAULT_CURVATURE_BOUND, **design_kwargs) -> None:
        self.curvature_bound = curvature_bound
        self.design_kwargs = design_kwargs
        self._designs: dict[str, RSCADesign] = {}
        self._delta_max: float | None = None
        self._occupancy: Occupancy | None = None

    def episode(self, env: gym.Env) -> ShieldEpisode:
        spec = _lane_env(env).shield_spec()
        continuous = spec.constraint_semantics == "continuous"
        between = (0,) if continuous else ()  # e_y holds between samples too
        key = cache_key(
            {
                "model": spec.model,
                "constraints": spec.constraints,
                "disturbance_bound": spec.disturbance_bound,
                "curvature_bound": self.curvature_bound,
                "options": self.design_kwargs,
                "between": list(between),
            }
        )
        if key not in self._designs:
            self._designs[key] = design_rsca(
                spec.model,
                spec.disturbance_bound,
                curvature_bound=self.curvature_bound,
                constraints=spec.constraints,
                between=between,
                **self.design_kwargs,
            )
        design = self._designs[key]
        lo, hi = design.psi_bound
        if spec.psi.size and (spec.psi.min() < lo - 1e-12 or spec.psi.max() > hi + 1e-12):
            raise ValueError(
                f"the road's psi_dot_des reaches [{spec.psi.min():.4g}, {spec.psi.max():.4g}] rad/s, outside the "
                f"design's [{lo:.4g}, {hi:.4g}] (curvature bound {self.curvature_bound:.4g} 1/m): raise curvature_bound"
            )
        if not continuous:
            _refuse_unseen_speeds(spec)
        self._continuous = continuous
        n_steps = spec.max_steps + 1
        zb = design.Z_box
        self._spec, self._n_steps = spec, n_steps
        self._min_width = float(zb.ub[0] - zb.lb[0])  # the tube's e_y extent: narrower corridors are pruned
        self._state_box = spec.constraints.state_box(spec.model.ts)  # X, built once per episode
        self._occupancy = predict_occupancy(spec.obstacles, n_steps, spec.model.ts)
        alternatives = self._corridors()
        self._labels = tuple(a.label for a in alternatives)
        # moving obstacles whose speed is not exactly known are predicted again every step
        self._refresh = any(o.v_lo < o.v_hi for o in spec.obstacles)
        self.breach = np.zeros(len(spec.obstacles), dtype=bool)
        return ShieldEpisode(design, alternatives, key)

    def _corridors(self, labels=None):
        """The episode's alternatives from the current occupancy (``labels``: recompute exactly these)."""
        spec = self._spec
        return lane_corridors(
            spec.constraints,
            spec.model.ts,
            spec.speed,
            self._n_steps,
            spec.obstacles,
            psi=spec.psi[: self._n_steps],
            s0=spec.s0,
            car_length=spec.car_length,
            occupancy=self._occupancy,
            labels=labels,
            min_width=self._min_width,
            state_box=self._state_box,
            continuous=self._continuous,
        )

    def schedule(self, env: gym.Env, k: int):
        """The alternatives predicted again from the obstacles' positions observed at step ``k``
        (same labels; each corridor only grows, so stored plans stay feasible: ``obstacles.py``).
        ``None`` when nothing can change (static obstacles, or exactly known speeds).
        ``self.breach`` (M,) flags obstacles seen outside their prediction (speed out of range)."""
        if not self._refresh or k == 0:
            return None
        spec, occ = self._spec, self._occupancy
        assert occ is not None  # predicted by episode()
        self._occupancy, breach = refresh_occupancy(
            occ, spec.obstacles, _lane_env(env).obstacle_rears, k, spec.model.ts
        )
        self.breach = breach
        return self._corridors(self._labels)

    def assumption_breach(self, env: gym.Env, k: int) -> bool:
        """An obstacle's rear at step ``k`` outside the occupancy predicted for it (speed out of range)."""
        occ = self._occupancy
        if occ is None or not self._spec.obstacles or k >= occ.rear.shape[1]:
            return False
        return not occ.contains_rears(_lane_env(env).obstacle_rears, k).all()

    def describe_step(self, env: gym.Env, k: int) -> str:
        """``"s = 67.2 m: obstacle 1 (e_y in [-8.00, -2.00] m)"``: the car's position at step ``k``
        and the obstacles it may overlap there (as predicted; swept over the step in continuous time)."""
        spec, occ = self._spec, self._occupancy
        if occ is None or not 0 <= k < occ.rear.shape[1]:
            return ""
        s_car = car_positions(self._n_steps, spec.speed, spec.model.ts, spec.s0)
        on = _overlaps(spec.obstacles, occ, s_car, spec.model.ts, spec.car_length, swept=self._continuous)
        names = [
            f"obstacle {i} (e_y in [{o.y_min:.2f}, {o.y_max:.2f}] m)" for i, o in enumerate(spec.obstacles) if on[i, k]
        ]
        return f"s = {s_car[k]:.1f} m: " + (
            ", ".join(names) if names else "no obstacle beside the car (the road edges)"
        )

    def on_reset(self, env: gym.Env, obs, info: dict):
        self._delta_max = float(_lane_env(env).delta_max)  # needed by to_input/to_action, also without a filter
        return obs, info

    def state(self, env: gym.Env) -> np.ndarray:
        return _lane_env(env).x

    def to_input(self, action: np.ndarray) -> np.ndarray:
        return np.asarray(action, dtype=np.float64).reshape(1) * self._steering_limit()

    def to_action(self, u: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(u, dtype=np.float64).reshape(1) / self._steering_limit(), -1.0, 1.0)

    def _steering_limit(self) -> float:
        if self._delta_max is None:
            raise RuntimeError("call reset() first: the adapter reads the env's steering limit at reset")
        return self._delta_max

    def obstacle_distance(self, env: gym.Env) -> float | None:
        e = _lane_env(env)
        front = e.s + e.car_length / 2
        ahead = [o.s - front for o in e.scenario.obstacles if o.s + o.length > front]
        return max(min(ahead), 0.0) if ahead else None


def _refuse_unseen_speeds(spec) -> None:
    """Under sampled semantics an obstacle is seen only if the car and it overlap at some instant:
    their relative travel per step must not exceed the car's length plus the obstacle's. Anything
    faster could pass through the car between two samples unnoticed: refused (``ValueError``)."""
    ts = spec.model.ts
    for i, o in enumerate(spec.obstacles):
        rel = max(abs(spec.speed - o.v_lo), abs(spec.speed - o.v_hi))
        if rel * ts > spec.car_length + o.length:
            raise ValueError(
                f"obstacle {i} moves {rel:.3g} m/s relative to the car ({rel * ts:.3g} m a step), more than the car's "
                f"length plus its own ({spec.car_length + o.length:.3g} m): under constraint_semantics='sampled' it "
                "could pass through the car between two samples; use constraint_semantics='continuous'"
            )


def _lane_env(env: gym.Env) -> Any:
    """The built-in ``LaneKeepingEnv`` under the wrappers (typed loosely: read by attribute)."""
    return env.unwrapped
