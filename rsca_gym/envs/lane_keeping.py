"""Lane keeping with obstacles on the disturbed lateral error dynamics (paper Sec. III and VI)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy.linalg import expm

from ..constraints import LaneConstraints
from ..model import LinearModel, VehicleParams, continuous_lateral_model, lateral_error_model
from ..obstacles import DEFAULT_CAR_LENGTH, Obstacle, car_positions, passing_bounds
from ..scenarios import Scenario
from .rendering import LaneRenderer

__all__ = ["LaneEpisodeSpec", "LaneKeepingEnv"]

DisturbanceSampler = Callable[[np.random.Generator, int, np.ndarray], np.ndarray]
SpeedSampler = Callable[[np.random.Generator, int, int, Obstacle], float]
SPEED_MODES = ("constant", "uniform")
SEMANTICS = ("continuous", "sampled")
BETWEEN_INSTANTS = 64  # instants per step (beyond the first) of the continuous-time check


@dataclass(frozen=True)
class LaneEpisodeSpec:
    """What a shield needs to know about the current episode (see ``LaneKeepingEnv.shield_spec``).

    ``psi`` (T+1,): the road's psi_dot_des (rad/s) at steps 0..T; ``s0``: the CoG's road position
    at step 0 (m); ``max_steps`` T; ``constraint_semantics``: "continuous" (the road edges and
    obstacles hold over every whole step) or "sampled" (at the sampling instants only). Everything
    else as in the env's constructor.
    """

    model: LinearModel
    constraints: LaneConstraints
    disturbance_bound: float
    obstacles: tuple[Obstacle, ...]
    psi: np.ndarray
    s0: float
    speed: float
    max_steps: int
    car_length: float
    constraint_semantics: str = "continuous"


class LaneKeepingEnv(gym.Env):
    """A car at constant speed on a 16 m wide road with obstacles, steered by its front wheels.

    ## Dynamics
    ``x_{k+1} = A x_k + B delta_k + E psi_dot_des_k + d_k`` with the exact discretisation
    (ts = 0.1 s) of the lateral error model, states ``x = [e_y, de_y, e_psi, de_psi]`` (m, m/s,
    rad, rad/s; e_y > 0 is left of the centre line), and a disturbance ``|d_i| <= d``
    drawn by ``disturbance_mode``: "uniform" (the paper), "vertex" (each component ±d, the worst
    case) or a callable ``(rng, k, x) -> d (4,)``. The road position advances by ``vx ts``.
    Obstacles keep their lateral position and move along the road: each step obstacle i advances
    by ``v_i ts`` with ``v_i`` drawn by ``obstacle_speed_mode``: "constant" (its ``speed``, the
    default), "uniform" (U(v_lo, v_hi) of its ``speed_range`` each step) or a callable
    ``(rng, k, i, obstacle) -> v`` (m/s); a speed outside the obstacle's range raises
    ``ValueError``. Parked obstacles (speed 0) never move.

    ## Action space
    ``Box(-1, 1, (1,), float32)``: the steering angle as a fraction of delta_max = 34 deg,
    ``delta = a * delta_max`` (rad; positive steers left). Actions outside [-1, 1] are clipped
    (``info["action_clipped"]``); NaN/inf or a wrong shape raise ``ValueError``.

    ## Observation space
    ``Box(-5, 5, (11 + preview,), float32)`` (``10 + preview`` with ``observe_obstacle_speed=False``),
    each entry normalised and clipped to [-5, 5]; "next obstacle" is the first one ahead of or
    alongside the car at its *current* position:

    | index | value | scale |
    |---|---|---|
    | 0 | e_y | R/2 - w/2 (7.1 m) |
    | 1 | de_y | 10 m/s |
    | 2 | e_psi | pi/2 rad |
    | 3 | de_psi | pi/(3 ts) rad/s |
    | 4 | speed vx | 20 m/s |
    | 5 | distance from the car's front to the next obstacle's start (0 while alongside) | 100 m (1 if none) |
    | 6 | next obstacle's y_min | R/2 (0 if none) |
    | 7 | next obstacle's y_max | R/2 (0 if none) |
    | 8 | next obstacle's length | 10 m (0 if none) |
    | 9 | 1 if an obstacle lies ahead or alongside, else 0 | - |
    | 10.. | road curvature kappa at the next ``preview`` steps | 1/500 1/m |
    | 10 + preview | next obstacle's speed minus the car's (its last step's speed; 0 if none) | 20 m/s |

    ## Rewards
    Per step: ``+1`` (progress at constant speed) ``- 0.5 (e_y / 7.1)^2`` (lane keeping)
    ``- 0.2 ((delta_k - delta_{k-1}) / delta_max)^2`` (smoothness). A constraint violation adds
    ``-collision_penalty`` (default 100) and ends the episode.

    ## Between samples
    ``constraint_semantics="continuous"`` (default): the car also must not leave the road or touch
    an obstacle *between* two samples. Over a step the input and psi_dot_des are held and the
    disturbance acts linearly in time, ``x(t + tau) = Phi(tau) x_t + Gamma(tau) delta_t +
    Gamma_E(tau) psi_t + (tau / ts) d_t`` (the exact flow of the continuous model); the car and
    the obstacles move at constant speed within the step. The env checks e_y against the road
    edges at 65 instants of every step, and against each obstacle at the instants of the exact
    time window in which their longitudinal extents overlap (its midpoint when no instant falls
    inside it): a crash between samples is seen unless it lasts less than ts / 64 and goes less
    than ~1e-4 m deep. ``"sampled"``: the paper's semantics, constraints at the sampling instants
    only (a short car or a fast obstacle can pass through one between two samples); the
    reproduction of the paper's experiment uses it (``evaluate.py --scenarios paper``).

    ## Episode end
    ``terminated`` on a constraint violation: leaving the road (|e_y| > R/2 - w/2), overlapping an
    obstacle (the car is a ``car_length`` x w rectangle), at a sample or between two (see Between
    samples), or |de_y| > 10 m/s, |e_psi| > pi/2, |de_psi| > pi/(3 ts) (at the samples); with ``terminate_on_violation=False`` the episode goes on (each violating
    step still pays the penalty and reports ``cost = 1``; experiments use this to follow a failed
    manoeuvre to its end). ``truncated`` when the car passes the end of the road.

    ## Info (every step)
    ``state`` (true x_k, (4,)), ``s`` (m), ``steering`` (rad), ``constraint_violation`` (bool),
    ``cost`` (1.0 on a violation, the Safety-Gymnasium convention), ``violation_depth_m`` (how far
    into the road edge or obstacle, 0 without a violation), ``action_clipped``,
    ``disturbance`` (d_{k-1}, (4,)), ``k``.

    ## Arguments
    | argument | default | meaning |
    |---|---|---|
    | ``scenario`` / ``scenario_sampler`` | ``Scenario()`` | the episode, or ``sampler(rng) -> Scenario`` per reset |
    | ``disturbance_mode`` | "uniform" | d_k: "uniform", "vertex" or ``(rng, k, x) -> d`` |
    | ``obstacle_speed_mode`` | "constant" | obstacle speeds: "constant", "uniform" or ``(rng, k, i, o) -> v`` |
    | ``observe_obstacle_speed`` | True | the last observation entry (False: the v0 layout) |
    | ``constraints``, ``params``, ``ts`` | paper | road/actuator limits, vehicle, sampling time (s) |
    | ``car_length`` | 4.5 m | the car's box length |
    | ``preview`` | 5 | curvature entries in the observation |
    | ``collision_penalty``, ``terminate_on_violation`` | 100, True | see Rewards and Episode end |
    | ``constraint_semantics`` | "continuous" | "continuous" or "sampled" (see Between samples) |

    ## Version History
    - v1: obstacles may move (``Obstacle.speed``, ``speed_range``; ``obstacle_speed_mode``) and the
      observation gains the next obstacle's relative speed (``11 + preview`` entries).
    - v0: static obstacles, ``10 + preview`` entries; ``gymnasium.make("rsca_gym/LaneKeeping-v0")``
      still gives this layout (``observe_obstacle_speed=False``), so policies trained on it load and
      act unchanged (``rsca_gym.agents.load_policy`` picks the layout from the saved policy).

    ## Scenarios
    ``reset(seed=..., options={"scenario": Scenario(...)})`` plays a scenario (its speed and
    disturbance level apply); otherwise the constructor's scenario, or a draw from
    ``scenario_sampler(rng)``. The same seed gives the same episode.
    """

    metadata: ClassVar[dict] = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        scenario_sampler: Callable[[np.random.Generator], Scenario] | None = None,
        disturbance_mode: str | DisturbanceSampler = "uniform",
        obstacle_speed_mode: str | SpeedSampler = "constant",
        observe_obstacle_speed: bool = True,
        constraints: LaneConstraints = LaneConstraints(),
        params: VehicleParams = VehicleParams(),
        ts: float = 0.1,
        car_length: float = DEFAULT_CAR_LENGTH,
        preview: int = 5,
        collision_penalty: float = 100.0,
        terminate_on_violation: bool = True,
        render_mode: str | None = None,
        constraint_semantics: str = "continuous",
    ) -> None:
        if constraint_semantics not in SEMANTICS:
            raise ValueError(f"constraint_semantics must be one of {SEMANTICS}, got {constraint_semantics!r}")
        self.constraint_semantics = constraint_semantics
        if not (isinstance(disturbance_mode, str) and disturbance_mode in ("uniform", "vertex")) and not callable(
            disturbance_mode
        ):
            raise ValueError(f"disturbance_mode must be 'uniform', 'vertex' or a callable, got {disturbance_mode!r}")
        if not (isinstance(obstacle_speed_mode, str) and obstacle_speed_mode in SPEED_MODES) and not callable(
            obstacle_speed_mode
        ):
            raise ValueError(
                f"obstacle_speed_mode must be 'constant', 'uniform' or a callable, got {obstacle_speed_mode!r}"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        if not (isinstance(preview, int) and preview >= 0):
            raise ValueError(f"preview must be an integer >= 0, got {preview!r}")
        self.default_scenario = scenario if scenario is not None else Scenario()
        self.scenario_sampler = scenario_sampler
        self.disturbance_mode = disturbance_mode
        self.obstacle_speed_mode = obstacle_speed_mode
        self.observe_obstacle_speed = bool(observe_obstacle_speed)
        self.constraints, self.params, self.ts = constraints, params, float(ts)
        self.car_length, self.preview = float(car_length), preview
        self.collision_penalty = float(collision_penalty)
        self.terminate_on_violation = bool(terminate_on_violation)
        self.render_mode = render_mode
        self.delta_max = constraints.max_steering
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        n_obs = 10 + preview + (1 if self.observe_obstacle_speed else 0)
        self.observation_space = spaces.Box(-5.0, 5.0, shape=(n_obs,), dtype=np.float32)
        self._X = constraints.state_box(self.ts)
        self._models: dict[float, LinearModel] = {}
        self._flows: dict[float, np.ndarray] = {}
        self._renderer: LaneRenderer | None = None
        self._obs_scale = np.array(
            [
                constraints.edge_limit,
                constraints.max_lateral_rate,
                constraints.max_heading_error,
                constraints.yaw_rate_factor / self.ts,
            ]
        )
        self._inv_scale = 1.0 / self._obs_scale
        self.scenario: Scenario | None = None

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        sc = options.get("scenario")
        if sc is None:
            sc = self.scenario_sampler(self.np_random) if self.scenario_sampler is not None else self.default_scenario
        if not isinstance(sc, Scenario):
            raise TypeError(f"options['scenario'] must be a Scenario, got {type(sc).__name__}")
        self.scenario = sc
        vx = sc.speed
        if vx not in self._models:
            self._models[vx] = lateral_error_model(vx, self.ts, self.params)
        self.model = self._models[vx]
        if self.constraint_semantics == "continuous" and vx not in self._flows:  # only where it is checked
            self._flows[vx] = _ey_flow(vx, self.ts, self.params)
        self._flow = self._flows.get(vx)
        self._A, self._B, self._E = self.model.A, self.model.B[:, 0], self.model.E[:, 0]
        self.vx, self.dbar = vx, sc.disturbance_bound
        self.max_steps = math.ceil(sc.length / (vx * self.ts))
        s = car_positions(self.max_steps + 1, vx, self.ts)
        self._kappa = sc.kappa(s)
        self._psi = vx * self._kappa
        self._obstacles = tuple(sorted(sc.obstacles, key=lambda o: o.s))
        self._start = np.array([o.s for o in self._obstacles], dtype=float)  # rears at step 0 (m)
        self.obstacle_rears = self._start.copy()  # rears now (m)
        self._obs_speed = np.array([o.speed for o in self._obstacles], dtype=float)  # last step's speeds
        self._moving = any(o.moving for o in self._obstacles)
        self._precompute_episode(s)
        self.x = np.array(sc.x0, dtype=float)
        self.k = 0
        self.s = 0.0
        self._delta_prev = 0.0
        self._path = [(self.s, self.x[0])]
        self._last_d = np.zeros(4)
        self._between_depth = 0.0
        viol = self._violation()
        info = self._info(0.0, viol, False)
        if self.render_mode == "human":
            self.render()
        return self._observation(), info

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape not in ((1,), ()):
            raise ValueError(f"action must have shape (1,), got {a.shape}")
        a = float(a.reshape(-1)[0])
        if not math.isfinite(a):
            raise ValueError(f"action must be finite, got {a!r}")
        clipped = not (-1.0 <= a <= 1.0)
        a = min(max(a, -1.0), 1.0)
        delta = a * self.delta_max
        d = self._disturbance()
        k = self.k
        x_prev, s_prev, rears_prev = self.x, self.s, self.obstacle_rears
        x = self._A @ self.x
        x += self._B * delta
        x += self._Epsi[k]
        x += d
        self.x = x
        self._last_d = d
        self.k = k + 1
        self.s = self.vx * self.ts * self.k  # the float of obstacles.car_positions (s0 = 0)
        if self._moving:
            self._move_obstacles(k)
        self._path.append((self.s, self.x[0]))
        viol = self._violation()
        self._between_depth = 0.0
        if self.constraint_semantics == "continuous":
            self._between_depth = self._violation_between(x_prev, delta, self._psi[k], d, s_prev, rears_prev)
            viol = viol or self._between_depth > 0.0
        ey = self.x[0] / self.constraints.edge_limit
        dd = (delta - self._delta_prev) / self.delta_max
        reward = 1.0 - 0.5 * ey * ey - 0.2 * dd * dd
        if viol:
            reward -= self.collision_penalty
        self._delta_prev = delta
        terminated = viol and self.terminate_on_violation
        truncated = (not terminated) and self.k >= self.max_steps
        info = self._info(delta, viol, clipped)
        if self.render_mode == "human":
            self.render()
        return self._observation(), float(reward), terminated, truncated, info

    def shield_spec(self) -> LaneEpisodeSpec:
        """The current episode's model, constraints, obstacles and curvature preview (for shields)."""
        if self.scenario is None:
            raise RuntimeError("call reset() before shield_spec()")
        return LaneEpisodeSpec(
            model=self.model,
            constraints=self.constraints,
            disturbance_bound=self.dbar,
            obstacles=self._obstacles,
            psi=self._psi.copy(),
            s0=0.0,
            speed=self.vx,
            max_steps=self.max_steps,
            car_length=self.car_length,
            constraint_semantics=self.constraint_semantics,
        )

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self._renderer is None:
            self._renderer = LaneRenderer(self.constraints, self.car_length)
        now = tuple(replace(o, s=float(r)) for o, r in zip(self._obstacles, self.obstacle_rears, strict=True))
        frame = self._renderer.draw(self.s, self.x[0], now, self._path)
        if self.render_mode == "rgb_array":
            return frame
        self._renderer.show(frame)
        return None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------ internals
    def _disturbance(self) -> np.ndarray:
        mode, dbar = self.disturbance_mode, self.dbar
        if mode == "uniform":
            return self.np_random.uniform(-dbar, dbar, 4)
        if mode == "vertex":
            return dbar * (2.0 * self.np_random.integers(0, 2, 4) - 1.0)
        d = np.asarray(mode(self.np_random, self.k, self.x.copy()), dtype=float)
        if d.shape != (4,) or not np.all(np.isfinite(d)):
            raise ValueError(f"the disturbance callable must return 4 finite numbers, got {d!r}")
        return d

    def _move_obstacles(self, k: int) -> None:
        """Advance every obstacle from step k to k + 1 by its speed of step k (m/s)."""
        mode = self.obstacle_speed_mode
        for i, o in enumerate(self._obstacles):
            if not o.moving:
                continue
            if mode == "constant":
                v = o.speed
            elif mode == "uniform":
                v = float(self.np_random.uniform(o.v_lo, o.v_hi))
            else:
                v = float(mode(self.np_random, k, i, o))
                if not (math.isfinite(v) and o.v_lo <= v <= o.v_hi):
                    raise ValueError(
                        f"obstacle {i}: speed {v!r} m/s at step {k} is outside its range [{o.v_lo}, {o.v_hi}]"
                    )
            self._obs_speed[i] = v
        if mode == "constant":  # the same floats as the shield's prediction (obstacles.predict_occupancy)
            self.obstacle_rears = self._start + self._obs_speed * (self.k * self.ts)
        else:
            self.obstacle_rears = self.obstacle_rears + self._obs_speed * self.ts

    def _overlapping_now(self) -> tuple[tuple[float, float], ...]:
        """``passing_bounds`` of the obstacles the car overlaps at the current step."""
        if not self._moving:
            return self._overlapping[min(self.k, len(self._overlapping) - 1)]
        half = self.car_length / 2
        w = self.constraints.vehicle_width
        return tuple(
            passing_bounds(o, w)
            for o, rear in zip(self._obstacles, self.obstacle_rears, strict=True)
            if self.s + half > rear and self.s - half < rear + o.length
        )

    def _precompute_episode(self, s: np.ndarray) -> None:
        """Everything that depends on the step only: obstacle overlaps, observation tail, E psi."""
        T = s.shape[0]
        half_len = self.car_length / 2
        self._Epsi = self._psi[:, None] * self._E[None, :]
        w = self.constraints.vehicle_width
        # per step: the (below, above) CoG bounds of every obstacle the car overlaps there; the same
        # floats as the shield's constraint (obstacles.passing_bounds): collision iff below < e_y < above
        self._overlapping = [
            tuple(passing_bounds(o, w) for o in self._obstacles if o.overlaps(sk, self.car_length)) for sk in s
        ]
        tail = np.zeros((T, 6 + self.preview), dtype=np.float32)
        tail[:, 0] = self.vx / 20.0
        half = self.constraints.road_half_width
        for k, sk in enumerate(s):
            nxt = next((o for o in self._obstacles if o.s + o.length > sk - half_len), None)
            if nxt is None:
                tail[k, 1] = 1.0
            else:
                tail[k, 1] = max(nxt.s - (sk + half_len), 0.0) / 100.0
                tail[k, 2:6] = (nxt.y_min / half, nxt.y_max / half, nxt.length / 10.0, 1.0)
        if self.preview:
            idx = np.minimum(np.arange(T)[:, None] + np.arange(1, self.preview + 1)[None, :], T - 1)
            tail[:, 6:] = self._kappa[idx] * 500.0
        np.clip(tail, -5.0, 5.0, out=tail)
        self._obs_tail = tail
        self._x_ub_list = self._X.ub.tolist()  # the state box is symmetric

    def _violation(self) -> bool:
        xs = self.x.tolist()  # plain floats: faster than numpy for four comparisons
        if any(not abs(v) <= b for v, b in zip(xs, self._x_ub_list, strict=True)):  # NaN counts as a violation
            return True
        e_y = xs[0]
        return any(below < e_y < above for below, above in self._overlapping_now())

    def _violation_depth(self) -> float:
        """How far the car is inside a forbidden region (m): past the road edge or into an obstacle
        (lateral penetration, at the sample or between the last two); for the other state bounds,
        the excess in that state's units."""
        xs = self.x.tolist()
        depth = max(abs(v) - b for v, b in zip(xs, self._x_ub_list, strict=True))
        for below, above in self._overlapping_now():
            depth = max(depth, min(xs[0] - below, above - xs[0]))
        return float(max(depth, self._between_depth))

    def _violation_between(self, x, delta: float, psi: float, d: np.ndarray, s0: float, rears0) -> float:
        """How deep (m, 0: not at all) the car left the road or entered an obstacle strictly between
        the last two samples (see Between samples in the class docstring)."""
        flow = self._flow
        assert flow is not None  # computed at reset under continuous semantics
        y = flow[:, :4] @ x + flow[:, 4] * delta + flow[:, 5] * psi + flow[:, 6] * d[0]  # e_y at the instants
        depth = float(np.max(np.abs(y[1:-1]))) - self.constraints.edge_limit
        depth = max(depth, 0.0)
        if not self._obstacles:
            return depth
        ts, vx, half = self.ts, self.vx, self.car_length / 2
        taus = flow[:, 7]
        w = self.constraints.vehicle_width
        for o, r0, r1 in zip(self._obstacles, rears0, self.obstacle_rears, strict=True):
            v = (r1 - r0) / ts  # the obstacle's constant speed over the step
            rel = vx - v
            # the open window (a, b) of tau in which the longitudinal extents overlap:
            # s0 + half + rel tau > r0  and  s0 - half + rel tau < r0 + length
            g1, g2 = s0 + half - r0, s0 - half - r0 - o.length
            if rel == 0.0:
                if not (g1 > 0.0 and g2 < 0.0):
                    continue
                a, b = 0.0, ts
            elif rel > 0.0:
                a, b = max(-g1 / rel, 0.0), min(-g2 / rel, ts)
            else:
                a, b = max(-g2 / rel, 0.0), min(-g1 / rel, ts)
            if not a < b:
                continue
            inside = (taus > a) & (taus < b)
            ys = y[inside] if inside.any() else np.array([self._ey_at(0.5 * (a + b), x, delta, psi, d)])
            below, above = passing_bounds(o, w)
            hit = (ys > below) & (ys < above)
            if hit.any():
                depth = max(depth, float(np.max(np.minimum(ys[hit] - below, above - ys[hit]))))
        return depth

    def _ey_at(self, tau: float, x, delta: float, psi: float, d: np.ndarray) -> float:
        """e_y at ``tau`` (s) into the step, from the exact flow (for windows between the instants)."""
        row = _ey_flow(self.vx, self.ts, self.params, taus=np.array([tau]))[0]
        return float(row[:4] @ x + row[4] * delta + row[5] * psi + row[6] * d[0])

    def _observation(self) -> np.ndarray:
        obs = np.empty(self.observation_space.shape[0], dtype=np.float32)
        t = self.x * self._inv_scale
        np.maximum(t, -5.0, out=t)
        np.minimum(t, 5.0, out=t)
        obs[:4] = t
        n_tail = 6 + self.preview
        obs[4 : 4 + n_tail] = self._obs_tail[min(self.k, self.max_steps)]
        if self._moving:
            self._next_obstacle_entries(obs)
        if self.observe_obstacle_speed:
            i = self._next_obstacle()
            obs[4 + n_tail] = 0.0 if i is None else np.clip((self._obs_speed[i] - self.vx) / 20.0, -5.0, 5.0)
        return obs

    def _next_obstacle(self) -> int | None:
        """Index of the first obstacle ahead of or alongside the car now (by its current rear)."""
        back = self.s - self.car_length / 2
        best = None
        for i, (o, rear) in enumerate(zip(self._obstacles, self.obstacle_rears, strict=True)):
            if rear + o.length > back and (best is None or rear < self.obstacle_rears[best]):
                best = i
        return best

    def _next_obstacle_entries(self, obs: np.ndarray) -> None:
        """Entries 5-9 from the obstacles' current positions (moving obstacles)."""
        i = self._next_obstacle()
        half = self.constraints.road_half_width
        if i is None:
            obs[5:10] = (1.0, 0.0, 0.0, 0.0, 0.0)
            return
        o = self._obstacles[i]
        gap = max(self.obstacle_rears[i] - (self.s + self.car_length / 2), 0.0)
        obs[5:10] = np.clip((gap / 100.0, o.y_min / half, o.y_max / half, o.length / 10.0, 1.0), -5.0, 5.0)

    def _info(self, delta: float, viol: bool, clipped: bool) -> dict:
        return {
            "state": self.x.copy(),
            "s": self.s,
            "steering": delta,
            "constraint_violation": viol,
            "cost": 1.0 if viol else 0.0,
            "violation_depth_m": self._violation_depth() if viol else 0.0,
            "action_clipped": clipped,
            "disturbance": self._last_d,
            "k": self.k,
        }


def _ey_flow(vx: float, ts: float, params: VehicleParams, taus: np.ndarray | None = None) -> np.ndarray:
    """``(len(taus), 8)``: e_y(t + tau) = row[:4] x_t + row[4] delta + row[5] psi + row[6] d_{e_y}
    from the exact flow of the continuous model (``expm``), and row[7] = tau; default instants
    ``tau = j ts / BETWEEN_INSTANTS``, j = 0..BETWEEN_INSTANTS. The env's own ground truth: it does
    not use the shield's ``intersample`` module."""
    Ac, Bc, Ec = continuous_lateral_model(vx, params)
    M = np.zeros((6, 6))
    M[:4, :4], M[:4, 4:5], M[:4, 5:6] = Ac, Bc, Ec
    if taus is None:  # the regular instants: powers of one step's flow (one matrix exponential)
        taus = ts * np.arange(BETWEEN_INSTANTS + 1) / BETWEEN_INSTANTS
        step, F = expm(M * (ts / BETWEEN_INSTANTS)), np.eye(6)
        rows = []
        for _ in taus:
            rows.append(F[0].copy())
            F = F @ step
    else:
        rows = [expm(M * tau)[0] for tau in taus]
    out = np.empty((taus.shape[0], 8))
    out[:, :6] = rows
    out[:, 6] = taus / ts
    out[:, 7] = taus
    return out
