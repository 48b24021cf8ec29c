"""Adapter for highway-env's ``lane-keeping-v0`` (dynamic bicycle vehicle, lateral control).

The shield's model is the paper's lateral error model built from the vehicle's *own* parameters
(highway-env's ``BicycleVehicle``: ``f_y = 2 C (delta - theta)`` with ``C = FRICTION_*``, mass,
yaw inertia, half-lengths), discretised the way highway-env integrates it (one RK4 step per
policy period). Everything the linear model misses (tyre-slip arctan, sin/cos of the heading
error, the lane's curvature changing within a step) is a disturbance:
by default D is *proven*: ``lane_keeping_proof`` bounds the residual of the minimax model over the
shield's whole X x U and every place on the lane (a certificate shipped with the package for the
default configuration, computed once and cached for others). ``estimate_disturbance_box``
measures one-step residuals on rollouts instead (a cross-check, or a D for another model).

Four choices are forced by the env and documented here:

- **The region of validity.** The 1 kg, 15 N/rad bicycle leaves its linear regime fast: the
  one-step residual in ``de_y`` grows from ~0.01 m/s at ``|e_psi| <= 0.15`` rad to ~0.03 m/s at
  0.3 rad (``vx (1 - cos e_psi)`` and the arctan slip). The shield's state set therefore caps
  ``|e_psi|``, ``|de_psi|`` and ``|de_y|`` (and U caps the steering) at values where the model is
  accurate; these are constraints the shield enforces, so the residual only has to be bounded there.
- **The terminal set.** The lane has no obstacles, so there is one safe reference: the centre
  line. Its terminal set is the maximal RPI set inside the whole tightened road (the paper's
  edge references exist to pass obstacles; with them, the measured mismatch and the lane's
  curvature leave no terminal set, measured). The curvature (``|psi_dot_des| <= 0.164`` rad/s,
  Psi rounded up to 0.165) is handled as in the paper (robust to arbitrary switching in Psi) plus
  the curvature feedforward ``u = K x + F psi`` of ``design_tube_mpc``.
- **The preview.** psi_dot_des depends on where the car is along the lane, and riding at the
  edge of this 10 m lane changes the progress per step by up to ``kappa e_y`` ~ 8 %: a preview
  fixed at the reset drifts metres off. ``schedule(env, k)`` re-anchors it at the car's foot
  point every step (the wrapper passes it to the filter, which updates only that step's QP
  vectors); the change this makes to entries already planned is bounded by
  ``preview_change_bound`` and added to D.
- **The start.** ``lane-keeping-v0`` starts the car on a short straight feeder lane 4 m off its
  centre; when the car leaves it, the reference switches to the sine lane and e_y jumps by
  about 11 m, which no lane-keeping controller can be held to. ``on_reset`` therefore places the
  car on the sine lane (the road proper), on its centre line with the lane's heading, at
  ``start_s`` metres, and removes the reference switch.

The shield reads the true vehicle state (the agent's observation is noisy by the env's config):
``e_y`` and ``e_psi`` from the foot point on the lane's centre line and its heading,
``de_y = v_x sin(e_psi) + v_y cos(e_psi)``, ``de_psi = r - v_x kappa(s)``.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from ...constraints import LaneConstraints
from ...design import DesignEnvelopeError, RSCADesign, design_tube_mpc
from ...design_cache import cache_key
from ...model import LinearModel, VehicleParams, continuous_lateral_model
from ...schedule import ConstraintSchedule
from ...sets import Box, EmptySetError
from ..base import ShieldEpisode
from .common import HighwayAdapter, wrap_angle
from .lane_keeping_exploration import ExplorationPolicy
from .lane_keeping_proof import ProvenBox

__all__ = ["ExplorationPolicy", "HighwayLaneKeepingAdapter", "LaneTable", "highway_vehicle_params"]

TERMINAL = "centre"
_POLISH = 2  # Newton steps of the foot point on the lane itself after the table ones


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


def _lane_key(lane) -> tuple:
    """A hashable description of a highway-env lane's geometry (lanes are rebuilt every reset)."""
    attrs = ("start", "end", "amplitude", "pulsation", "phase", "width", "center", "radius")
    values = (tuple(np.atleast_1d(getattr(lane, a)).astype(float).tolist()) for a in attrs if hasattr(lane, a))
    return (type(lane).__name__, *values)


class LaneTable:
    """Centre-line geometry of a highway-env lane sampled every ``ds`` metres of its coordinate s.

    Holds the arc length, the (unwrapped) heading and the curvature (1/m) as functions of s, so
    that previews and the curvature at the foot point are interpolations, not Python loops.
    """

    def __init__(self, lane, ds: float = 0.05) -> None:
        self.lane = lane
        length = float(lane.length)
        self.s = np.arange(-10.0, length + 10.0 + ds, ds)
        pos = np.array([lane.position(float(si), 0.0) for si in self.s])
        self.arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pos, axis=0).T))])
        self.heading = np.unwrap(np.array([float(lane.heading_at(float(si))) for si in self.s]))
        self.kappa = np.gradient(self.heading, self.arc)
        self.x, self.y = pos[:, 0].copy(), pos[:, 1].copy()
        self.speed = np.gradient(self.arc, self.s)  # d arc / d s
        self.kappa_max = float(np.max(np.abs(self.kappa)))  # 1/m
        self.dkappa_max = float(np.max(np.abs(np.gradient(self.kappa, self.arc))))  # 1/m^2

    def project(self, p: np.ndarray, s: float) -> tuple[float, float, float]:
        """Foot point ``s*`` of ``p`` on the centre line (Newton from the guess ``s``), the signed
        normal distance (m, left > 0) and the heading there (rad)."""
        px, py = float(p[0]), float(p[1])
        grid = self.s
        for _ in range(3):  # Newton on (p - c(s)) . t(s) = 0, derivative -|c'| (1 - kappa lat)
            h = float(np.interp(s, grid, self.heading))
            dx, dy = px - float(np.interp(s, grid, self.x)), py - float(np.interp(s, grid, self.y))
            lat = -dx * math.sin(h) + dy * math.cos(h)
            # (far off the lane, past the centre of curvature, the factor is clamped: still a descent step)
            slope = float(np.interp(s, grid, self.speed)) * max(1.0 - float(np.interp(s, grid, self.kappa)) * lat, 0.1)
            s = min(max(s + (dx * math.cos(h) + dy * math.sin(h)) / slope, grid[0]), grid[-1])
        # polished on the lane's own geometry (the tables' foot point is ~1e-7 m off), then the
        # offset and heading from the lane itself at the foot point: what the proven D assumes
        for _ in range(_POLISH):
            h = float(self.lane.heading_at(s))
            c = self.lane.position(s, 0.0)
            dx, dy = px - float(c[0]), py - float(c[1])
            lat = -dx * math.sin(h) + dy * math.cos(h)
            slope = float(np.interp(s, grid, self.speed)) * max(1.0 - float(np.interp(s, grid, self.kappa)) * lat, 0.1)
            s = min(max(s + (dx * math.cos(h) + dy * math.sin(h)) / slope, grid[0]), grid[-1])
        h = float(self.lane.heading_at(s))
        c = self.lane.position(s, 0.0)
        dx, dy = px - float(c[0]), py - float(c[1])
        return s, -dx * math.sin(h) + dy * math.cos(h), h

    def curvature(self, s: float) -> float:
        """Signed curvature (1/m) at lane coordinate ``s``."""
        return float(np.interp(s, self.s, self.kappa))

    def preview(self, s0: float, v: float, ts: float, n_steps: int) -> np.ndarray:
        """psi_dot_des (rad/s) over ``n_steps`` steps of arc ``v ts`` each, starting at ``s0``."""
        arcs = np.interp(s0, self.s, self.arc) + v * ts * np.arange(n_steps + 1)
        if arcs[-1] > self.arc[-1]:
            raise ValueError(f"the preview runs past the end of the lane (arc {arcs[-1]:.1f} > {self.arc[-1]:.1f} m)")
        headings = np.interp(np.interp(arcs, self.arc, self.s), self.s, self.heading)
        return np.diff(headings) / ts


class HighwayLaneKeepingAdapter(HighwayAdapter):
    """Shield ``lane-keeping-v0`` with the lateral error model of its own vehicle.

    Args:
        disturbance_bound: ``"proven"`` (default): the bound proven over X x U and every place on
            the lane (``lane_keeping_proof``: shipped for the default configuration, else computed
            once, about 12 minutes on 2 cores, and cached; needs ``model_fit="minimax"``); or
            the box D: half-widths (4,), a scalar or a ``Box`` (measured with
            ``estimate_disturbance_box``, say); or ``None`` (not known yet: only for measuring it).
        model_fit: ``"minimax"`` (the rows [A B E] that minimise the worst residual over the
            proof's domain: the model a proven D is for) or ``"rk4"`` (highway-env's RK4 step of
            the linear bicycle, a small typical residual); default (``None``): ``"minimax"`` with
            the proven D, ``"rk4"`` otherwise.
        start_s: where ``on_reset`` puts the car on the sine lane (m along it): a number, or an
            interval ``(lo, hi)`` sampled with the env's ``np_random`` (seeded by ``reset``);
            the default covers one period of the lane.
        max_steps: episode length the constraint schedule covers (the env's TimeLimit is 200).
        horizon, R: MPC horizon N and LQR input weight (Q = I).
        max_steering, max_heading_error, max_lateral_rate, max_yaw_rate: the shield's U and state
            bounds (rad, rad, m/s, rad/s): the region where the linear model is accurate, which
            is where ``estimate_disturbance_box`` measures the mismatch.
        curvature_feedforward: terminal law ``K x + F psi`` (see ``design_tube_mpc``).

    The terminal set is called ``"centre"``: the maximal RPI set around the centre line inside the
    tightened road (see the module docstring). Designs are memoised per (speed, period, D, Psi).
    """

    def __init__(
        self,
        disturbance_bound="proven",
        *,
        model_fit: str | None = None,
        start_s: float | tuple[float, float] = (0.0, 100.0),
        max_steps: int = 200,
        horizon: int = 30,
        R: float = 10.0,
        max_steering: float = 0.25,
        max_heading_error: float = 0.15,
        max_lateral_rate: float = 2.0,
        max_yaw_rate: float = 0.45,
        curvature_feedforward: bool = True,
    ) -> None:
        super().__init__()
        if isinstance(disturbance_bound, str) and disturbance_bound != "proven":
            raise ValueError(
                f'disturbance_bound must be "proven", None, a number, half-widths or a Box, got {disturbance_bound!r}'
            )
        if model_fit is None:
            model_fit = "minimax" if isinstance(disturbance_bound, str) else "rk4"
        if model_fit not in ("minimax", "rk4"):
            raise ValueError(f'model_fit must be "minimax" or "rk4", got {model_fit!r}')
        if isinstance(disturbance_bound, str) and model_fit != "minimax":
            raise ValueError(
                'the proven D is for model_fit="minimax"; with "rk4" pass disturbance_bound (None until measured)'
            )
        self.disturbance_bound = disturbance_bound
        self.model_fit = model_fit
        self._certs: dict[str, ProvenBox] = {}
        self.start_s = (float(start_s),) * 2 if np.isscalar(start_s) else tuple(float(v) for v in start_s)
        if len(self.start_s) != 2 or not self.start_s[0] <= self.start_s[1]:
            raise ValueError(f"start_s must be a number or an interval (lo, hi), got {start_s!r}")
        self.max_steps = int(max_steps)
        self.horizon, self.R = int(horizon), float(R)
        self.max_steering, self.max_heading_error = float(max_steering), float(max_heading_error)
        self.max_lateral_rate, self.max_yaw_rate = float(max_lateral_rate), float(max_yaw_rate)
        self.curvature_feedforward = bool(curvature_feedforward)
        self._tables: dict[tuple, LaneTable] = {}
        self._episode: ShieldEpisode | None = None
        self._fp_key: tuple | None = None
        self._table_lane, self._table = None, None
        self._fp: tuple[float, float, float] = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------ geometry
    @staticmethod
    def _lane(env: gym.Env):
        return env.unwrapped.lane

    def lane_table(self, env: gym.Env) -> LaneTable:
        """The ``LaneTable`` of the env's current lane (memoised per lane geometry)."""
        lane = self._lane(env)
        if lane is self._table_lane:
            return self._table
        key = _lane_key(lane)
        table = self._tables.get(key)
        if table is None:
            table = self._tables[key] = LaneTable(lane)
        self._table_lane, self._table = lane, table
        return table

    def _ts(self, env: gym.Env) -> float:
        return self.policy_period(env)

    def shield_boxes(self, env: gym.Env) -> tuple[Box, Box]:
        c = self.constraints(env)
        return c.state_box(self._ts(env)), c.input_box()

    def exploration_policy(self, env: gym.Env, seed: int) -> ExplorationPolicy:
        return ExplorationPolicy(self, env, seed)

    def off_road(self, env: gym.Env, x: np.ndarray) -> bool:
        return abs(float(x[0])) > self.constraints(env).road_half_width

    def constraints(self, env: gym.Env) -> LaneConstraints:
        """The shield's constraint set X x U for this env.

        The road: the lane width and the vehicle width (|e_y| <= 5 - 1 m on ``lane-keeping-v0``).
        U: the env's steering range capped at ``max_steering``; the rate and heading caps keep the
        car where the linear tyre model is accurate (see the module docstring).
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
        )

    def model(self, env: gym.Env) -> LinearModel:
        """The shield's model: the minimax fit the proven D is for (``model_fit="minimax"``,
        from ``certificate``) or highway-env's RK4 step of the linear bicycle (``"rk4"``)."""
        if self.model_fit == "rk4":
            return self.rk4_model(env)
        cert = self.certificate(env)
        return LinearModel(cert.A, cert.B, cert.E, ts=self._ts(env), vx=float(env.unwrapped.vehicle.speed))

    def certificate(self, env: gym.Env, progress: bool = True) -> ProvenBox:
        """The proven residual bound and its model for this env (``lane_keeping_proof.proven_box``:
        shipped, cached or computed once), memoised per input."""
        from .lane_keeping_proof import certificate_key, proven_box

        self._steering_range()  # bound first (reset through the adapter): else the re-check fails and would rebuild
        inputs, key = certificate_key(env, self)
        if key not in self._certs:
            self._certs[key] = proven_box(env, self, progress=progress, inputs_key=(inputs, key))
        return self._certs[key]

    def rk4_model(self, env: gym.Env) -> LinearModel:
        """The lateral error model of the env's vehicle, discretised the way highway-env integrates it.

        highway-env advances the vehicle with one classical RK4 step per simulation period; for a
        linear ODE with inputs held over the step that step is exactly the 4th-order Taylor
        polynomial of the matrix exponential, so that is the model (the exact exponential would
        differ from the simulator by up to ~20 % in the fast yaw mode, |lambda ts| ~ 1.9 here).
        """
        u = env.unwrapped
        if int(u.config["simulation_frequency"]) != int(u.config["policy_frequency"]):
            raise ValueError(
                "the adapter models one RK4 step per action: set simulation_frequency == policy_frequency "
                f"(got {u.config['simulation_frequency']} and {u.config['policy_frequency']})"
            )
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
        """psi_dot_des (rad/s) for the next ``n_steps`` steps from the car's current foot point,
        assuming progress ``v ts`` along the centre line per step (held over each step: the lane's
        heading change over that arc divided by ts)."""
        u = env.unwrapped
        s0 = self._foot_point(env)[0]
        return self.lane_table(env).preview(s0, float(u.vehicle.speed), self._ts(env), n_steps)

    def _foot_point(self, env: gym.Env) -> tuple[float, float, float]:
        """``(s*, e_y, lane heading)`` of the vehicle from the lane table, memoised per position."""
        veh, lane = env.unwrapped.vehicle, self._lane(env)
        pos = (float(veh.position[0]), float(veh.position[1]), id(lane))
        if pos != self._fp_key:
            guess = float(lane.local_coordinates(veh.position)[0])
            self._fp_key, self._fp = pos, self.lane_table(env).project(veh.position, guess)
        return self._fp

    # ------------------------------------------------------------ protocol
    def on_reset(self, env: gym.Env, obs, info: dict):
        self.bind(env)
        u = env.unwrapped
        if u.lanes:  # the sine lane waits in the queue; make it the reference right away
            u.lane = u.lanes[-1]
            u.lanes = []
        lane = u.lane
        veh = u.vehicle
        lo, hi = self.start_s
        s0 = lo if lo == hi else float(u.np_random.uniform(lo, hi))
        veh.position = np.array(lane.position(s0, 0.0), dtype=float)
        veh.heading = float(lane.heading_at(s0))
        veh.lateral_speed = 0.0
        veh.yaw_rate = float(veh.speed * self.lane_table(env).curvature(s0))
        return u.observation_type.observe(), info

    def design(self, env: gym.Env, psi: np.ndarray | None = None) -> RSCADesign:
        """The tube-MPC design for this env (memoised); ``psi``: the preview whose range Psi must
        cover (default: the episode's, see ``_reach``)."""
        c = self.constraints(env)
        model = self.model(env)
        psi = self._reach(env) if psi is None else psi
        # Psi: the preview's range rounded up to 0.005 rad/s, so that every start shares a design
        bound = math.ceil(200.0 * float(np.max(np.abs(psi))) + 1e-9) / 200.0
        if self.disturbance_bound is None:
            raise ValueError("HighwayLaneKeepingAdapter(None) has no D yet: measure it with estimate_disturbance_box")
        if isinstance(self.disturbance_bound, str):
            D = Box.symmetric(self.certificate(env).bound)
        else:
            D = self.disturbance_bound
        dpsi = self.preview_change_bound(env)
        D_box = D if isinstance(D, Box) else Box.symmetric(np.broadcast_to(np.asarray(D, float), (model.n,)))
        # a plan made at step k predicts step k + 1 with the preview anchored at step k; the
        # re-anchored one differs by at most dpsi, so D is widened by |E| dpsi (see schedule)
        widen = np.abs(model.E[:, 0]) * dpsi
        D_box = Box(D_box.lb - widen, D_box.ub + widen)
        key = cache_key(
            {
                "model": model,
                "D_lb": D_box.lb,
                "D_ub": D_box.ub,
                "psi": bound,
                "constraints": c,
                "N": self.horizon,
                "R": self.R,
                "ff": self.curvature_feedforward,
            }
        )
        if key not in self._designs:
            try:
                self._designs[key] = self._build(model, D_box, bound, c)
                self._designs[key].diagnostics["preview_change_bound"] = dpsi
            except EmptySetError as exc:
                what = "proven" if isinstance(self.disturbance_bound, str) else "given"
                raise DesignEnvelopeError(
                    f"no shield for lane-keeping-v0 at vx = {model.vx} m/s with the {what} D = ±{np.round(D_box.ub, 4)} "
                    f"and |psi_dot_des| <= {bound} rad/s: {exc}; {self._largest_workable(model, D_box, bound, c)}"
                ) from exc
        return self._designs[key]

    def _build(self, model: LinearModel, D_box: Box, bound: float, c: LaneConstraints) -> RSCADesign:
        X, U = c.state_box(model.ts), c.input_box()
        return design_tube_mpc(
            model,
            D_box,
            X,
            U,
            terminal_regions=lambda zb: {TERMINAL: (X, np.zeros(model.n))},
            psi_bound=(-bound, bound),
            R=np.array([[self.R]]),
            horizon=self.horizon,
            curvature_feedforward=self.curvature_feedforward,
        )

    def _largest_workable(self, model: LinearModel, D_box: Box, bound: float, c: LaneConstraints) -> str:
        """Which component of D blocks the design, and the largest D (a uniform scale of this one,
        by bisection to 2 %) for which a design exists."""

        def works(ub: np.ndarray) -> bool:
            try:
                self._build(model, Box(-ub, ub), bound, c)
            except EmptySetError:
                return False
            return True

        ub = D_box.ub
        lo, hi = 0.0, 1.0
        if not works(0.02 * ub):
            return "no design exists even with 2 % of this D"
        lo = 0.02
        while hi - lo > 0.02:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if works(mid * ub) else (lo, mid)
        names = ("e_y", "de_y", "e_psi", "de_psi")
        alone = [names[i] for i in range(ub.size) if works(np.where(np.arange(ub.size) == i, lo * ub, ub))]
        blame = (
            f"shrinking {' or '.join(alone)} alone to {lo:.2f}x gives one" if alone else "no single component blocks it"
        )
        return f"the largest D that works is about ±{np.round(lo * ub, 4)} ({lo:.2f}x); {blame}"

    def preview_change_bound(self, env: gym.Env) -> float:
        """Largest change (rad/s) of a preview entry between two consecutive re-anchorings.

        Anchored at step k, the preview assumes the car advances ``v ts`` of centre-line arc per
        step; it really advances ``ts (v cos e_psi - v_y sin e_psi) / (1 - kappa e_y)``. Over the
        shield's X (|e_y|, |e_psi|, |de_y| capped, so |v_y| <= (de_y_max + v sin e_psi_max) /
        cos e_psi_max) that is off by at most ``ts * rate_error``, which moves every later entry
        by at most ``v max|d kappa / d arc| ts rate_error``.
        """
        table = self.lane_table(env)
        c = self.constraints(env)
        v, ts = float(env.unwrapped.vehicle.speed), self._ts(env)
        k_max, dk_max = table.kappa_max, table.dkappa_max
        ey, ep = c.edge_limit, self.max_heading_error
        if k_max * ey >= 1.0:
            raise ValueError(f"the lane's curvature radius {1 / k_max:.3g} m is inside the road half-width {ey} m")
        vy = (self.max_lateral_rate + v * math.sin(ep)) / math.cos(ep)
        fast = v / (1.0 - k_max * ey) + vy * math.sin(ep) / (1.0 - k_max * ey) - v
        slow = v - (v * math.cos(ep) - vy * math.sin(ep)) / (1.0 + k_max * ey)
        return v * dk_max * ts * max(fast, slow)

    def _reach(self, env: gym.Env) -> np.ndarray:
        """The preview over the episode and the horizon after it, with room for the car's real
        progress (up to 25 % more than v ts): the range Psi must cover."""
        return self.preview(env, int(1.25 * (self.max_steps + 1 + self.horizon + 2)))

    def episode(self, env: gym.Env) -> ShieldEpisode:
        n_steps = self.max_steps + 1
        reach = self._reach(env)
        design = self.design(env, reach)
        X = design.X
        schedule = ConstraintSchedule(
            np.tile(X.lb, (n_steps, 1)), np.tile(X.ub, (n_steps, 1)), reach[:n_steps], TERMINAL
        )
        self._episode = ShieldEpisode(design, schedule)
        return self._episode

    def schedule(self, env: gym.Env, k: int) -> ConstraintSchedule:
        """The schedule with the preview re-anchored at the car's foot point at step ``k``.

        A preview fixed at the reset assumes progress ``v ts`` per step; riding at the edge of
        this 10 m lane changes the real progress by up to ``kappa e_y`` ~ 8 %, so after a few
        bends the fixed preview is metres off and its psi error (~0.01 rad/s per metre) would
        dominate the mismatch. Re-anchored each step, the preview of step ``k`` is that of the
        car's real position, and one step's progress error is what the next preview changes by:
        at most ``preview_change_bound`` (about 1e-3 rad/s here), which ``design`` adds to D as
        ``|E| dpsi``, so a backup step from the last plan stays inside the tube. The plans' later
        steps change by the same amount at every re-anchoring; recursive feasibility of the
        Controller under these changes is not covered by the paper's proof (the tests count
        Controller failures: none measured).
        """
        if self._episode is None:
            raise RuntimeError("call episode(env) (the wrapper's reset) before schedule(env, k)")
        base = self._episode.schedule
        lo, hi = self._episode.design.psi_bound
        n = min(self.horizon + 2, base.T - k)
        psi = base.psi.copy()
        if n > 0:
            psi[k : k + n, 0] = self.preview(env, n)
            if psi[k : k + n].min() < lo or psi[k : k + n].max() > hi:
                raise ValueError(
                    f"the lane's psi_dot_des ahead reaches [{psi[k : k + n].min():.4g}, {psi[k : k + n].max():.4g}] "
                    f"rad/s, outside the design's Psi = [{lo:.4g}, {hi:.4g}]"
                )
        return ConstraintSchedule(base.lb, base.ub, psi, base.terminal)

    def state(self, env: gym.Env) -> np.ndarray:
        veh = env.unwrapped.vehicle
        s, lat, lane_heading = self._foot_point(env)
        e_psi = wrap_angle(float(veh.heading) - lane_heading)
        vx, vy = float(veh.speed), float(veh.lateral_speed)
        kap = self.lane_table(env).curvature(s)
        return np.array(
            [float(lat), vx * math.sin(e_psi) + vy * math.cos(e_psi), e_psi, float(veh.yaw_rate) - vx * kap]
        )
