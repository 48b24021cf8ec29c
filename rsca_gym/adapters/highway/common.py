"""What the highway-env adapters share: the steering map, the policy period, design memos, and the
measurement of the disturbance box D from one-step residuals.

highway-env maps a ``ContinuousAction`` a in [-1, 1] to a steering angle with ``utils.lmap``
(after clipping); ``HighwayAdapter.steering`` repeats exactly those float operations, so the input
the shield certifies is bit for bit the one the env applies. Each adapter chooses its physical
input through ``input_of`` / ``steering_of`` (the lane-keeping adapter certifies the steering
angle delta itself, the racetrack adapter the kinematic slip angle beta = atan(tan(delta) / 2),
in which highway-env's kinematic ``Vehicle`` turns linearly).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from ...design import RSCADesign
from ...sets import Box
from ..base import ShieldAdapter

__all__ = ["HighwayAdapter", "Transitions", "collect_transitions", "estimate_disturbance_box", "wrap_angle"]

_log = logging.getLogger("rsca_gym.adapters.highway")


def wrap_angle(a: float) -> float:
    """``a`` (rad) wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


class HighwayAdapter(ShieldAdapter):
    """Base of the highway-env adapters (see the module docstring).

    Subclasses implement ``model(env)``, ``shield_boxes(env) -> (X, U)``, ``state(env)``,
    ``preview(env, n)``, ``exploration_policy(env, seed)`` and the ``ShieldAdapter`` protocol.
    ``max_steps``: the episode length a constraint schedule covers.
    """

    max_steps: int = 200

    def __init__(self) -> None:
        self._delta_max: float | None = None
        self._designs: dict[str, RSCADesign] = {}

    # ------------------------------------------------------------ steering
    def bind(self, env: gym.Env) -> None:
        """Read the env's steering range (called by ``on_reset``)."""
        lo, hi = env.unwrapped.config["action"].get("steering_range") or env.unwrapped.action_type.steering_range
        if not math.isclose(-lo, hi):
            raise ValueError(f"the adapter needs a symmetric steering range, got {lo, hi}")
        self._delta_max = float(hi)

    def _steering_range(self) -> float:
        if self._delta_max is None:
            raise RuntimeError("the adapter is not bound to an env yet: reset the env through the adapter first")
        return self._delta_max

    def steering(self, action: np.ndarray) -> np.ndarray:
        """The steering angle (rad, (1,)) highway-env applies for ``action``: its ``ContinuousAction``
        clips to [-1, 1] and maps with ``utils.lmap``; the same float operations in the same order."""
        lo, hi = -self._steering_range(), self._steering_range()
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(1), -1, 1)
        return lo + (a - (-1)) * (hi - lo) / (1 - (-1))

    def action_for(self, delta: np.ndarray) -> np.ndarray:
        """The action whose ``steering`` is ``delta`` (rad), up to the rounding of the map (float64)."""
        lo, hi = -self._steering_range(), self._steering_range()
        return np.clip((np.asarray(delta, dtype=np.float64).reshape(1) - lo) * 2.0 / (hi - lo) - 1.0, -1.0, 1.0)

    def input_of(self, delta: np.ndarray) -> np.ndarray:
        """The shield's physical input for a steering angle (default: the angle itself, rad)."""
        return delta

    def steering_of(self, u: np.ndarray) -> np.ndarray:
        """The steering angle (rad) of a shield input (the inverse of ``input_of``)."""
        return u

    def to_input(self, action: np.ndarray) -> np.ndarray:
        return self.input_of(self.steering(action))

    def to_action(self, u: np.ndarray) -> np.ndarray:
        return self.action_for(self.steering_of(np.asarray(u, dtype=np.float64).reshape(1)))

    # ------------------------------------------------------------ shared facts
    @staticmethod
    def policy_period(env: gym.Env) -> float:
        """Seconds between two actions (1 / ``policy_frequency``)."""
        return 1.0 / float(env.unwrapped.config["policy_frequency"])

    def shield_boxes(self, env: gym.Env) -> tuple[Box, Box]:
        """The shield's state and input sets (X, U) for this env."""
        raise NotImplementedError

    def exploration_policy(self, env: gym.Env, seed: int):
        """A driver that excites X x U (SB3 ``predict`` interface), for ``estimate_disturbance_box``."""
        raise NotImplementedError

    def off_road(self, env: gym.Env, x: np.ndarray) -> bool:
        """Whether an exploration rollout has left the region worth measuring (default: a state
        beyond twice the shield's bounds)."""
        X, _ = self.shield_boxes(env)
        return not bool(np.all(np.abs(x) <= 2 * np.maximum(np.abs(X.lb), np.abs(X.ub))))

    def residual_previews(self, env: gym.Env) -> np.ndarray:
        """The preview entries a one-step residual must be measured against at this step: by default
        only the one anchored now (``preview(env, 1)``)."""
        return self.preview(env, 1)[:1]


@dataclass(frozen=True)
class Transitions:
    """One-step data of the shield's model: ``x (M, n)``, ``u (M, m)``, ``psi (M, p)`` and the next
    state ``x_next (M, n)``, in the shield's coordinates. A step measured against two preview
    entries (``residual_previews``) gives two rows with the same x, u and x_next."""

    x: np.ndarray
    u: np.ndarray
    psi: np.ndarray
    x_next: np.ndarray

    def residuals(self, model) -> np.ndarray:
        """``x_next - (A x + B u + E psi)`` (M, n) in ``model`` (a ``LinearModel``)."""
        return self.x_next - (self.x @ model.A.T + self.u @ model.B.T + self.psi @ model.E.T)


def collect_transitions(
    env: gym.Env, adapter: HighwayAdapter, policy=None, episodes: int = 10, seed: int = 0, max_steps: int | None = None
) -> Transitions:
    """Roll out ``policy`` (SB3 ``predict`` interface; default ``adapter.exploration_policy``)
    unshielded for ``episodes`` episodes (seeds ``seed, seed + 1, ...``, at most ``max_steps``
    steps each, default the episode's), with its inputs clipped to the shield's U, and keep the
    steps that start inside the shield's state set X (the shield keeps the car there), each with
    the shield's preview entries of that step (``residual_previews``)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    xs, us, ps, x1s = [], [], [], []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        obs, info = adapter.on_reset(env, obs, info)
        pol = adapter.exploration_policy(env, seed + ep) if policy is None else policy
        X, U = adapter.shield_boxes(env)
        x = adapter.state(env)
        for _ in range(adapter.max_steps if max_steps is None else min(max_steps, adapter.max_steps)):
            a, _ = pol.predict(obs, deterministic=True)
            u = np.clip(adapter.to_input(a), U.lb, U.ub)
            previews = adapter.residual_previews(env)  # the shield's preview(s) of this step
            obs, _, term, trunc, _ = env.step(adapter.to_action(u))
            x1 = adapter.state(env)
            if X.contains(x, tol=0.0):
                for psi_k in np.atleast_1d(previews):
                    xs.append(x)
                    us.append(u)
                    ps.append([float(psi_k)])
                    x1s.append(x1)
            x = x1
            if term or trunc or adapter.off_road(env, x):
                break
    if not xs:
        raise RuntimeError("no transitions collected: the policy left the shield's state set at once")
    return Transitions(np.array(xs), np.array(us), np.array(ps), np.array(x1s))


def estimate_disturbance_box(
    env: gym.Env,
    adapter: HighwayAdapter,
    policy=None,
    episodes: int = 10,
    seed: int = 0,
    margin: float = 1.5,
    floor: float = 1e-4,
) -> Box:
    """Measure D from one-step residuals ``d_k = x_{k+1} - (A x_k + B u_k + E psi_k)``.

    The transitions of ``collect_transitions`` (``policy`` unshielded over ``episodes`` episodes
    from ``seed``, steps that start inside the shield's X; psi_k is the shield's preview of the
    step, anchored at the car's position and, where the adapter re-anchors it every step, also the
    entry anchored one step earlier, which a backup from the previous plan relies on:
    ``residual_previews``), against ``adapter.model(env)``.
    Returns the symmetric box ``margin * max_k |d_k|`` (at least ``floor`` per component) and logs
    the residual count, the raw maximum and D at INFO level (logger ``rsca_gym.adapters.highway``).
    """
    if not (math.isfinite(margin) and margin >= 1.0):
        raise ValueError(f"margin must be >= 1 (a safety factor on the measured residuals), got {margin!r}")
    data = collect_transitions(env, adapter, policy, episodes, seed)
    res = data.residuals(adapter.model(env))
    r = np.max(np.abs(res), axis=0)
    D = Box.symmetric(np.maximum(margin * r, floor))
    _log.info(
        "estimate_disturbance_box: %d residuals from %d episodes, max |d| = %s, D = ±%s (margin %.2f)",
        len(res),
        episodes,
        np.array2string(r, precision=3),
        np.array2string(D.ub, precision=3),
        margin,
    )
    return D
