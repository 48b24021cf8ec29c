"""Adapter for highway-env's ``lane-keeping-v0`` (dynamic bicycle vehicle, lateral control).

The shield's model is the paper's lateral error model built from the vehicle's *own* parameters
(highway-env's ``BicycleVehicle``: ``f_y = 2 C (delta - theta)`` with ``C = FRICTION_*``, mass,
yaw inertia, half-lengths), discretised at the env's policy period. Everything the linear model
misses (tyre-angle nonlinearity, lane-geometry approximations, RK4 vs. zero-order hold) is a
disturbance: ``estimate_disturbance_box`` measures one-step residuals on rollouts and the design
uses that bound with a margin, so the guarantee rests on a measured box.

Status: the pieces work and are tested (state, model, residual estimate), but with the measured
mismatch (about 0.02-0.08 m/s per step in de_y, growing with steering and yaw rate: the 1 kg,
15 N/rad tyre model's arctan slip) and the lane's curvature (|psi_dot_des| up to 0.172 rad/s,
treated as an arbitrarily switching disturbance) no robust terminal set exists, so ``episode``
raises ``DesignEnvelopeError``; with D = {0} the design exists.

Two choices are documented here because they are forced by the env:

- **The start.** ``lane-keeping-v0`` starts the car on a short straight feeder lane 4 m off its
  centre; when the car leaves it, the reference switches to the sine lane and e_y jumps by
  about 11 m, which no lane-keeping controller can be held to. ``on_reset`` therefore places the
  car on the sine lane (the road proper), on its centre line with the lane's heading, at
  ``start_s`` metres, and removes the reference switch.
- **The state.** The shield reads the true vehicle state (the agent's observation is noisy by the
  env's config): ``e_y`` and ``e_psi`` from the lane's local coordinates and heading,
  ``de_y = v_x sin(e_psi) + v_y cos(e_psi)``, ``de_psi = r - v_x kappa(s)``.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from ..constraints import LaneConstraints
from ..design import RSCADesign, design_rsca
from ..model import LinearModel, VehicleParams, continuous_lateral_model
from ..obstacles import lane_schedule
from ..sets import Box
from .base import ShieldAdapter, ShieldEpisode

__all__ = ["HighwayLaneKeepingAdapter", "estimate_disturbance_box", "highway_vehicle_params"]


def highway_vehicle_params(vehicle_cls) -> VehicleParams:
    """The paper's VehicleParams from a highway-env ``BicycleVehicle`` class (its tyre model uses
    ``f_y = 2 FRICTION (delta - theta)``, i.e. a cornering stiffness ``C = FRICTION`` per tyre)."""
    return VehicleParams(
        C_af=float(vehicle_cls.FRICTION_FRONT),
        C_ar=float(vehicle_cls.FRICTION_REAR),
        l_f=float(vehicle_cls.LENGTH_A),
        l_r=float(vehicle_cls.LENGTH_B),
        I_z=float(vehicle_cls.INERTIA_Z),
        m=float(vehicle_cls.MASS),
        w=float(vehicle_cls.WIDTH),
    )


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class HighwayLaneKeepingAdapter(ShieldAdapter):
    """Shield ``lane-keeping-v0`` with the lateral error model of its own vehicle.

    Args:
        disturbance_bound: the box D (half-widths (4,), a scalar, or a ``Box``); measure it with
            ``estimate_disturbance_box``. Required for ``episode``.
        start_s: where ``on_reset`` puts the car on the sine lane (m along it).
        max_steps: episode length the constraint schedule covers (the env's TimeLimit is 200).
        epsilon, horizon, R: design parameters (band width in m, MPC horizon, LQR input weight).
        max_steering, max_heading_error, max_lateral_rate, max_yaw_rate: the shield's U and state
            bounds (rad, rad, m/s, rad/s), the region where the linear model is accurate.
        curvature_feedforward: terminal law ``K (x - x_sr) + F psi`` (see ``design_tube_mpc``).

    Status: with the box measured by ``estimate_disturbance_box`` (times 1.5) the design has no
    terminal set for these defaults nor for any combination we tried on a grid over U, the rate
    bounds, epsilon, Q and R (one combination worked for one measured box and failed for the next
    measurement): ``episode`` then raises ``DesignEnvelopeError``. The measured mismatch and the
    lane's curvature are the limit; see the module docstring.
    """

    def __init__(
        self,
        disturbance_bound=None,
        *,
        start_s: float = 20.0,
        max_steps: int = 200,
        epsilon: float = 2.0,
        horizon: int = 30,
        max_steering: float = 0.3,
        max_heading_error: float = 0.3,
        max_lateral_rate: float = 3.0,
        max_yaw_rate: float = 0.6,
        curvature_feedforward: bool = True,
        R: float = 100.0,
    ) -> None:
        self.disturbance_bound = disturbance_bound
        self.start_s, self.max_steps = float(start_s), int(max_steps)
        self.epsilon, self.horizon = epsilon, horizon
        self.max_steering, self.max_heading_error = max_steering, max_heading_error
        self.max_lateral_rate, self.max_yaw_rate = max_lateral_rate, max_yaw_rate
        self.curvature_feedforward = curvature_feedforward
        self.R = float(R)
        self._designs: dict[tuple, RSCADesign] = {}

    # ------------------------------------------------------------ geometry
    @staticmethod
    def _lane(env: gym.Env):
        return env.unwrapped.lane

    @staticmethod
    def curvature(lane, s: np.ndarray | float, h: float = 0.05) -> np.ndarray:
        """Signed curvature (1/m) of ``lane`` at longitudinal coordinates ``s`` (finite differences
        of the lane heading per arc length)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        out = np.empty_like(s)
        for i, si in enumerate(s):
            p0, p1 = lane.position(si - h, 0.0), lane.position(si + h, 0.0)
            arc = float(np.hypot(*(p1 - p0)))
            out[i] = _wrap(lane.heading_at(si + h) - lane.heading_at(si - h)) / max(arc, 1e-9)
        return out

    def _ts(self, env: gym.Env) -> float:
        return 1.0 / float(env.unwrapped.config["policy_frequency"])

    def constraints(self, env: gym.Env) -> LaneConstraints:
        """The shield's constraint set X x U for this env.

        The road: the lane width and the vehicle width. U: the env's steering range, capped at
        ``max_steering``; the rate and heading bounds keep the car where the linear tyre model is
        accurate, which is where ``estimate_disturbance_box`` measures the mismatch (outside it the
        residuals of highway-env's 1 kg, 15 N/rad bicycle grow fast: tyre-slip arctan, sin/cos).
        """
        u = env.unwrapped
        lo, hi = u.config["action"]["steering_range"]
        return LaneConstraints(
            road_half_width=self._lane(env).width / 2,
            vehicle_width=float(type(u.vehicle).WIDTH),
            max_lateral_rate=self.max_lateral_rate,
            max_heading_error=self.max_heading_error,
            yaw_rate_factor=self.max_yaw_rate * self._ts(env),
            max_steering=float(min(-lo, hi, self.max_steering)),
            epsilon=self.epsilon,
        )

    def model(self, env: gym.Env) -> LinearModel:
        """The lateral error model of the env's vehicle, discretised the way highway-env integrates it.

        highway-env advances the vehicle with one classical RK4 step per policy period; for a linear
        ODE with inputs held over the step that step is exactly the 4th-order Taylor polynomial of
        the matrix exponential, so that is the model (the exact exponential would differ from the
        simulator by up to ~20 % in the fast yaw mode, |lambda ts| ~ 1.9 here).
        """
        u = env.unwrapped
        vx, ts = float(u.vehicle.speed), self._ts(env)
        Ac, Bc, Ec = continuous_lateral_model(vx, highway_vehicle_params(type(u.vehicle)))
        n = Ac.shape[0]
        M = np.zeros((n + 2, n + 2))
        M[:n, :n], M[:n, n : n + 1], M[:n, n + 1 :] = Ac, Bc, Ec
        Phi, term = np.eye(n + 2), np.eye(n + 2)
        for j in range(1, 5):
            term = term @ (M * ts) / j
            Phi = Phi + term
        return LinearModel(Phi[:n, :n], Phi[:n, n : n + 1], Phi[:n, n + 1 :], ts=ts, vx=vx)

    def preview(self, env: gym.Env, n_steps: int) -> np.ndarray:
        """psi_dot_des (rad/s) at the next ``n_steps`` steps, assuming progress ``v ts`` along the lane."""
        u = env.unwrapped
        lane = self._lane(env)
        s0, _ = lane.local_coordinates(u.vehicle.position)
        v, ts = float(u.vehicle.speed), self._ts(env)
        # arc length to lane coordinate: integrate ds/darc along the way
        s, out = float(self.project(lane, u.vehicle.position)[0]), np.empty(n_steps)
        for k in range(n_steps):
            p0, p1 = lane.position(s, 0.0), lane.position(s + 0.1, 0.0)
            s_next = s + v * ts * 0.1 / max(float(np.hypot(*(p1 - p0))), 1e-9)
            # psi_dot_des held over the step: the mean curvature between s and s_next
            out[k] = v * float(np.mean(self.curvature(lane, np.linspace(s, s_next, 5))))
            s = s_next
        return out

    # ------------------------------------------------------------ protocol
    def on_reset(self, env: gym.Env, obs, info: dict):
        self.bind(env)
        u = env.unwrapped
        if u.lanes:  # the sine lane waits in the queue; make it the reference right away
            u.lane = u.lanes[-1]
            u.lanes = []
        lane = u.lane
        veh = u.vehicle
        veh.position = np.array(lane.position(self.start_s, 0.0), dtype=float)
        veh.heading = float(lane.heading_at(self.start_s))
        veh.lateral_speed = 0.0
        veh.yaw_rate = float(veh.speed * self.curvature(lane, self.start_s)[0])
        return u.observation_type.observe(), info

    def episode(self, env: gym.Env) -> ShieldEpisode:
        if self.disturbance_bound is None:
            raise ValueError(
                "HighwayLaneKeepingAdapter needs disturbance_bound: measure it with estimate_disturbance_box"
            )
        c = self.constraints(env)
        model = self.model(env)
        psi = self.preview(env, self.max_steps + 1)
        bound = 1.05 * float(np.max(np.abs(psi))) + 1e-6
        D = self.disturbance_bound
        key = (model.vx, model.ts, bound, repr(D), c)
        if key not in self._designs:
            self._designs[key] = design_rsca(
                model,
                D,
                psi_bound=(-bound, bound),
                constraints=c,
                horizon=self.horizon,
                curvature_feedforward=self.curvature_feedforward,
            )
        schedule = lane_schedule(c, model.ts, model.vx, self.max_steps + 1, (), psi=psi)
        return ShieldEpisode(self._designs[key], schedule, key)

    @staticmethod
    def project(lane, position: np.ndarray) -> tuple[float, float]:
        """Foot point ``s*`` on the lane's centre line and the signed normal distance (m, left > 0).

        highway-env's ``SineLane.local_coordinates`` measures the offset along the straight
        reference's normal, not the curve's; with slopes up to 17 deg that is 4 % off, so the
        foot point is found by three Newton steps on ``(p - c(s)) . t(s) = 0``.
        """
        p = np.asarray(position, dtype=float)
        s, _ = lane.local_coordinates(p)
        s = float(s)
        for _ in range(3):
            c = np.asarray(lane.position(s, 0.0))
            h = float(lane.heading_at(s))
            t = np.array([math.cos(h), math.sin(h)])
            dc = (np.asarray(lane.position(s + 0.01, 0.0)) - c) / 0.01
            s += float((p - c) @ t) / max(float(np.hypot(*dc)), 1e-9)
        c = np.asarray(lane.position(s, 0.0))
        h = float(lane.heading_at(s))
        lat = float((p - c) @ np.array([-math.sin(h), math.cos(h)]))
        return s, lat

    def state(self, env: gym.Env) -> np.ndarray:
        u = env.unwrapped
        veh, lane = u.vehicle, self._lane(env)
        s, lat = self.project(lane, veh.position)
        e_psi = _wrap(float(veh.heading) - float(lane.heading_at(s)))
        vx, vy = float(veh.speed), float(veh.lateral_speed)
        kap = float(self.curvature(lane, s)[0])
        return np.array(
            [float(lat), vx * math.sin(e_psi) + vy * math.cos(e_psi), e_psi, float(veh.yaw_rate) - vx * kap]
        )

    def to_input(self, action: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(action, dtype=np.float64).reshape(1), -1.0, 1.0) * self._delta_max

    def to_action(self, u: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(u, dtype=np.float64).reshape(1) / self._delta_max, -1.0, 1.0)

    def bind(self, env: gym.Env) -> None:
        """Read the env's steering range (called by ``on_reset``)."""
        lo, hi = env.unwrapped.config["action"]["steering_range"]
        if not math.isclose(-lo, hi):
            raise ValueError(f"the adapter needs a symmetric steering range, got {lo, hi}")
        self._delta_max = float(hi)


def estimate_disturbance_box(
    env: gym.Env,
    adapter: HighwayLaneKeepingAdapter,
    policy,
    episodes: int = 10,
    seed: int = 0,
    margin: float = 1.5,
    floor: float = 1e-4,
) -> Box:
    """Measure D from one-step residuals ``d_k = x_{k+1} - (A x_k + B u_k + E psi_k)``.

    Rolls out ``policy`` (SB3 ``predict`` interface) unshielded for ``episodes`` episodes, with
    its inputs clipped to the shield's U, and keeps the residuals of steps that start inside the
    shield's state set X (the shield keeps the car there). Returns the symmetric box
    ``margin * max_k |d_k|`` (at least ``floor`` per component); the caller reports it.
    """
    res = []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        obs, info = adapter.on_reset(env, obs, info)
        model = adapter.model(env)
        c = adapter.constraints(env)
        psi = adapter.preview(env, adapter.max_steps + 1)
        X, U = c.state_box(model.ts), c.input_box()
        x = adapter.state(env)
        for k in range(adapter.max_steps):
            a, _ = policy.predict(obs, deterministic=True)
            u = np.clip(adapter.to_input(a), U.lb, U.ub)
            obs, _, term, trunc, _ = env.step(adapter.to_action(u).astype(np.float32))
            x1 = adapter.state(env)
            pred = model.A @ x + model.B @ u + model.E[:, 0] * psi[k]
            if X.contains(x, tol=0.0):
                res.append(x1 - pred)
            x = x1
            if term or trunc or abs(x[0]) > c.road_half_width:
                break
    if not res:
        raise RuntimeError("no residuals collected: the policy left the road at once")
    r = np.max(np.abs(np.array(res)), axis=0)
    return Box.symmetric(np.maximum(margin * r, floor))
