"""Adapter for highway-env's ``racetrack-v0``: a kinematic car on a closed two-lane track, IDM traffic.

    env = rsca_gym.SafetyWrapper(gym.make("racetrack-v0"), adapter=HighwayRacetrackAdapter())

**The model.** highway-env moves its kinematic ``Vehicle`` with ``simulation_frequency /
policy_frequency`` (15 / 5 = 3) explicit Euler steps per action: the position by
``v [cos(psi + beta), sin(psi + beta)] dt`` with the heading before the update, then the heading
by ``v sin(beta) / (L/2) dt``, where ``beta = atan(tan(delta) / 2)`` is the slip angle of the
steering angle delta and L = 5 m. Relative to the track's centre line (``track.py``), with
``x = [e_y, e_psi]`` (m, rad), these Euler steps linearised at x = 0, beta = 0 and composed over
one policy period give ``x+ = A x + B beta + E psi_dot`` (``psi_dot`` the road's heading rate).

**Steady-cornering coordinates.** On a curve of constant psi_dot the car settles at e_y = 0 with
``e_psi* = X_psi psi_dot`` and ``beta* = U_psi psi_dot`` (``(A - I) X_psi + B U_psi = -E``). The
shield works in the coordinates ``x~ = x - X_psi psi_k``, ``u~ = beta - U_psi psi_k``, in which
exactly ``x~+ = A x~ + B u~ + X_psi (psi_k - psi_{k+1}) + d``: the known preview is the change of
the road's heading rate from one step to the next, ``w_k = psi_k - psi_{k+1}``, which is small on
a track of arcs and straights (the paper's terminal sets must be robust to an arbitrarily
switching preview: ±0.75 rad/s of psi_dot here leaves no terminal set, ±0.15 rad/s of w does).
The caps on |e~_psi| and |u~| bound the course angle ``e_psi + beta = e~_psi + u~`` in which
``sin`` is nearly linear; e_y is the same in both coordinates, so the road and the other vehicles
constrain it directly. ``state``, ``to_input`` and ``to_action`` convert with the psi_k of the
car's current foot point; ``to_input`` goes through highway-env's own steering map and
``beta = atan(tan(delta) / 2)``, exactly invertible. Everything the linear model misses (``sin``,
the speed along the road ``v cos(e_psi + beta) / (1 - kappa e_y)``, the preview's own error) is
the disturbance, measured by ``estimate_disturbance_box`` over the shield's X x U.

**The preview** is re-anchored at the car every step (``schedule``): the road's heading change
over each step's progress ``v ts / (1 - kappa e_y)`` from the car's foot point, at its current
offset. The residual is measured against both the preview anchored at the step and the one
anchored a step earlier (what a backup from the previous plan assumed), so D covers both.

**The constraints.** The road: |e_y| <= lane width - vehicle width / 2 - the centre line's
smoothing deviation (both lanes are drivable); |e_psi| and |beta| are capped to where the linear
model is accurate (``max_heading_error``, ``max_slip``). Terminal sets: bands of width
``terminal_band`` around each lane's centre and the road's centre.

**Traffic.** Every other vehicle is a moving obstacle under a declared envelope: it stays in its
lane (laterally its lane's centre ± its half width, widened by ``lateral_margin`` and by the tilt
of a car at ``vehicle_heading_error``) and its speed stays within ``speed_margin`` (m/s) of its
speed at the reset. Its longitudinal position along the centre line is predicted as a set and
refreshed every step (``obstacles.refresh_occupancy``). The ego's own progress along the centre
line is uncertain too (``v cos(e_psi + beta) / (1 - kappa e_y)`` over the shield's X x U), so the
car's longitudinal extent at step t is the interval of every progress it can have made. A vehicle
outside its envelope is an *assumption breach* (``assumption_breach``), reported by the wrapper.
"""

from __future__ import annotations

import hashlib
import math

import gymnasium as gym
import numpy as np

from ...constraints import LaneConstraints
from ...corridors import lane_corridors
from ...design import DesignEnvelopeError, RSCADesign, design_tube_mpc
from ...design_cache import cache_key
from ...model import LinearModel
from ...obstacles import Obstacle, Occupancy, predict_occupancy, refresh_occupancy
from ...proof_runs import ProvenBox
from ...refusals import design_envelope
from ...sets import Box, EmptySetError
from ..base import ShieldEpisode
from .common import HighwayAdapter, wrap_angle
from .racetrack_fit import SHIPPED, RacetrackExploration, RacetrackFit, fit_key, shipped_fit
from .racetrack_traffic import RacetrackTraffic, _over_frames
from .track import Track

__all__ = ["DEFAULT_RACETRACK_D", "HighwayRacetrackAdapter", "RacetrackExploration"]

# The default: the model and D shipped for the env's configuration (``racetrack_fit.SHIPPED``, a
# minimax fit with D from held-out episodes); refused where none was made. These values are the D
# once measured at 15 Hz for the linearised model (1.2 x ±[0.0100 m, 0.0040 rad]); the default
# stands for the shipped fit, whose D at 15 Hz is smaller (README).
DEFAULT_RACETRACK_D = (0.0121, 0.0049)
PSI_GRID, PSI_OFFSETS, PSI_MARGIN = 0.05, 9, 1.1  # the preview's bound: anchors every 0.05 m, 9 offsets, +10 %
_PSI_BOUNDS: dict[tuple, tuple[float, float]] = {}  # (track, v, ts, e, N) -> (grid max, Psi)
_TRACKS: dict[str, Track] = {}  # keyed by every lane's configuration
TERMINALS = {"lane0": -0.5, "centre": 0.0, "lane1": 0.5}  # band centres as fractions of the lane width


class HighwayRacetrackAdapter(RacetrackTraffic, HighwayAdapter):
    """Shield ``racetrack-v0`` (see the module docstring).

    Args:
        disturbance_bound: D as half-widths ``(e_y, e_psi)`` (m, rad) or a ``Box``, for the
            linearised model; default (``DEFAULT_RACETRACK_D``) the model and D fitted for the
            env's configuration and these caps (``racetrack_fit.SHIPPED``), refused if there is
            none; ``"proven"``: the minimax model and the D proven for it over the shield's whole
            X x U and every place on the track (``racetrack_proof``; shipped for the default
            configurations, else proven once, about 16 minutes, and cached), refused with the
            largest D that has a design where the proven one has none.
        fit: a ``RacetrackFit`` (``fit_racetrack_model``) whose model and D to use instead of the
            shipped one; it must have been made for the env's configuration and these caps.
        horizon, R: MPC horizon N (steps of the policy period) and LQR input weight (Q = I).
        max_heading_error, max_slip: the shield's caps on |e~_psi| and |u~| (rad), the heading
            error and slip relative to steady cornering (see the module docstring).
        terminal_band: width (m) of the terminal sets' bands (around each lane's centre and the road's).
        speed_margin: other vehicles' speeds are assumed within this (m/s) of their speed at reset
            (along the centre line that is times ``1 / (1 -+ kappa e_lane)``: their lanes are off the
            centre line, so on a curve they gain or lose on it).
        lateral_margin: added (m) to each side of another vehicle's lateral extent.
        progress_tolerance: relative widening of their speed range along the centre line (their
            lateral wobble; measured 0.847-1.203 x their speed against 0.858-1.198 without it).
        vehicle_heading_error: their heading relative to their lane is assumed below this (rad).
        curvature_feedforward: terminal law ``K x + F psi`` (see ``design_tube_mpc``).
    """

    reanchors_preview = True  # the preview is re-anchored on the track every step: no reference paths

    def __init__(
        self,
        disturbance_bound=DEFAULT_RACETRACK_D,
        *,
        horizon: int = 40,
        R: float = 1.0,
        max_heading_error: float = 0.25,
        max_slip: float = 0.25,
        terminal_band: float = 1.0,
        speed_margin: float = 1.0,
        lateral_margin: float = 0.2,
        progress_tolerance: float = 0.03,
        vehicle_heading_error: float = 0.1,
        curvature_feedforward: bool = True,
        fit: RacetrackFit | None = None,
    ) -> None:
        super().__init__()
        if fit is not None and disturbance_bound is not DEFAULT_RACETRACK_D:
            raise ValueError("give a fit (its model and D) or a disturbance_bound (for the linearised model), not both")
        if isinstance(disturbance_bound, str) and disturbance_bound != "proven":
            raise ValueError(f'disturbance_bound must be "proven", half-widths or a Box, got {disturbance_bound!r}')
        if fit is not None and not isinstance(fit, RacetrackFit):
            raise ValueError(f"fit must be a RacetrackFit (fit_racetrack_model), got {type(fit).__name__}")
        self.disturbance_bound, self.fit = disturbance_bound, fit
        self.horizon, self.R = int(horizon), float(R)
        self.max_heading_error, self.max_slip = float(max_heading_error), float(max_slip)
        self.terminal_band = float(terminal_band)
        self.speed_margin, self.lateral_margin = float(speed_margin), float(lateral_margin)
        self.progress_tolerance = float(progress_tolerance)
        self.vehicle_heading_error = float(vehicle_heading_error)
        self.curvature_feedforward = bool(curvature_feedforward)
        for name in (
            "max_heading_error",
            "max_slip",
            "terminal_band",
            "speed_margin",
            "lateral_margin",
            "progress_tolerance",
        ):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {getattr(self, name)!r}")
        self.track: Track | None = None
        self.track_digest: str | None = None
        self._env: gym.Env | None = None
        self._X_psi, self._U_psi = np.zeros(2), 0.0
        self._pv_key, self._pv = None, None
        self._s: float | None = None  # the ego's unwrapped arc length at its last projection (m)
        self._fp_key: tuple | None = None
        self._fp = (0.0, 0.0, 0.0)
        self._prev_preview: np.ndarray | None = None
        self._car_s: tuple[np.ndarray, np.ndarray] | None = None  # the ego's last progress prediction
        self.ego_breach = False  # the ego left its own progress prediction this episode
        self._episode: ShieldEpisode | None = None
        self._occupancy: Occupancy | None = None
        self.max_steps = 1500
        self._certs: dict[str, ProvenBox] = {}

    # ------------------------------------------------------------ geometry
    def bind(self, env: gym.Env) -> None:
        super().bind(env)
        u = env.unwrapped
        if type(u.vehicle).__name__ != "Vehicle":
            raise ValueError(
                f"the adapter models highway-env's kinematic Vehicle, got {type(u.vehicle).__name__} "
                "(racetrack-v0 with 'dynamical': False)"
            )
        net = u.road.network
        key = repr(
            sorted((f, t, repr(lane.to_config())) for f, ts in net.graph.items() for t, ls in ts.items() for lane in ls)
        )
        if key not in _TRACKS:  # (per process: a track is built once, its holes scanned with highway-env)
            _TRACKS[key] = Track(net)
        self.track, self._track_key = _TRACKS[key], key
        self.track_digest = hashlib.sha256(key.encode()).hexdigest()[:16]  # the lanes the track is made of
        self._env = env
        self._X_psi, self._U_psi = self.steady_state(env)
        self.max_steps = math.ceil(float(u.config["duration"]) * float(u.config["policy_frequency"]))

    def _foot_point(self, env: gym.Env) -> tuple[float, float, float]:
        """``(s, e_y, heading)`` of the ego (s unwrapped over laps), memoised per position."""
        veh = env.unwrapped.vehicle
        key = (float(veh.position[0]), float(veh.position[1]))
        if key != self._fp_key:
            tr = self.track
            s_mod, lat, head = tr.project(veh.position, None if self._s is None else self._s)
            if self._s is None:
                s = s_mod
            else:  # the unwrapped arc length nearest to the last one
                s = s_mod + round((self._s - s_mod) / tr.length) * tr.length
            self._s = s
            self._fp_key, self._fp = key, (s, lat, head)
        return self._fp

    # ------------------------------------------------------------ the model
    def speed(self, env: gym.Env) -> float:
        return float(env.unwrapped.vehicle.speed)

    def road_model(self, env: gym.Env) -> LinearModel:
        """highway-env's Euler steps of the kinematic car, linearised and composed over one policy
        period: ``x+ = A x + B beta + E psi_dot`` (x = [e_y, e_psi], see the module docstring)."""
        u = env.unwrapped
        frames = int(u.config["simulation_frequency"]) // int(u.config["policy_frequency"])
        if frames * int(u.config["policy_frequency"]) != int(u.config["simulation_frequency"]):
            raise ValueError("simulation_frequency must be a multiple of policy_frequency")
        v, dt = self.speed(env), 1.0 / float(u.config["simulation_frequency"])
        L = float(type(u.vehicle).LENGTH)
        A1 = np.array([[1.0, v * dt], [0.0, 1.0]])
        B1 = np.array([[v * dt], [2.0 * v * dt / L]])
        # the road bends away from a straight substep of length v dt by kappa (v dt)^2 / 2: e_y
        # loses psi_dot v dt^2 / 2 per substep (psi_dot = kappa v), e_psi loses psi_dot dt
        E1 = np.array([[-v * dt * dt / 2.0], [-dt]])
        A, B, E = np.eye(2), np.zeros((2, 1)), np.zeros((2, 1))
        for _ in range(frames):
            A, B, E = A1 @ A, A1 @ B + B1, A1 @ E + E1
        return LinearModel(A, B, E, ts=self.policy_period(env), vx=v)

    def steady_state(self, env: gym.Env) -> tuple[np.ndarray, float]:
        """``(X_psi (2,), U_psi)``: the steady cornering state and slip per unit psi_dot, with e_y = 0."""
        m = self.road_model(env)
        M = np.column_stack([(m.A - np.eye(2))[:, 1], m.B[:, 0]])
        e_psi, beta = np.linalg.solve(M, -m.E[:, 0])
        return np.array([0.0, e_psi]), float(beta)

    def linear_model(self, env: gym.Env) -> LinearModel:
        """The linearised model in steady-cornering coordinates: ``x~+ = A x~ + B u~ + X_psi w``
        with the preview ``w_k = psi_k - psi_{k+1}`` (rad/s)."""
        m = self.road_model(env)
        X_psi, _ = self.steady_state(env)
        return LinearModel(m.A, m.B, X_psi.reshape(2, 1), ts=m.ts, vx=m.vx)

    def fit_in_force(self, env: gym.Env) -> RacetrackFit | None:
        """The fit whose model and D the shield uses: the one given, else (with the default D) the
        one shipped for this configuration; ``None`` with a D of one's own (the linearised model).
        Raises ``DesignEnvelopeError`` for a fit made for another configuration, or none shipped."""
        if self.disturbance_bound is not DEFAULT_RACETRACK_D:
            return None
        key = fit_key(env, self)
        fit = self.fit if self.fit is not None else shipped_fit(env, self)
        if fit is None:
            made = "; ".join(str(dict(f.key)) for f in SHIPPED) or "none"
            raise DesignEnvelopeError(
                f"HighwayRacetrackAdapter has no model fitted for {key} (fits are shipped for: {made}). "
                "Fit one without traffic: fit = fit_racetrack_model(gym.make('racetrack-v0', config={..., "
                "'other_vehicles': 0}), HighwayRacetrackAdapter(...)), then HighwayRacetrackAdapter(fit=fit); "
                "or pass disturbance_bound=D for the linearised model (estimate_disturbance_box)"
            )
        if not fit.matches(key):
            raise DesignEnvelopeError(f"the fit was made for {dict(fit.key)}, this env and adapter are {key}")
        return fit

    def model(self, env: gym.Env) -> LinearModel:
        """The shield's model: the proven certificate's (``disturbance_bound="proven"``), the fit's
        in force (``fit_in_force``), else the linearised one."""
        return self._model_and_D(env)[0]

    def certificate(self, env: gym.Env, progress: bool = True) -> ProvenBox:
        """The proven residual bound and its model for this env and these caps
        (``racetrack_proof.proven_box``: shipped, cached or computed once), memoised per input."""
        from .racetrack_proof import certificate_key, proven_box

        if self.track is None:
            raise RuntimeError("the adapter is not bound to an env: reset the wrapped env first")
        _, key = certificate_key(env, self)
        if key not in self._certs:
            self._certs[key] = proven_box(env, self, progress=progress)
        return self._certs[key]

    def _model_and_D(self, env: gym.Env):
        """``(model, D)`` in force: the certificate's, the fit's, or the linearised model with the D given."""
        if isinstance(self.disturbance_bound, str):
            from .racetrack_proof import disturbance_of

            cert = self.certificate(env)
            m = self.road_model(env)
            model = LinearModel(cert.A, cert.B, cert.E, ts=m.ts, vx=m.vx)
            return model, tuple(float(v) for v in disturbance_of(cert.bound, cert.E))
        fit = self.fit_in_force(env)
        return self._model_of(env, fit), (self.disturbance_bound if fit is None else fit.D)

    def _model_of(self, env: gym.Env, fit: RacetrackFit | None) -> LinearModel:
        if fit is None:
            return self.linear_model(env)
        m = self.road_model(env)
        return fit.model(m.ts, m.vx)

    def _psi_now(self, env: gym.Env) -> float:
        """The road's heading rate (rad/s) of the step starting at the car's current foot point."""
        return float(self._psi_preview(env, 1)[0])

    def input_of(self, delta: np.ndarray) -> np.ndarray:
        """``u~ = beta - U_psi psi_k`` with ``beta = atan(tan(delta) / 2)`` (rad)."""
        return np.arctan(0.5 * np.tan(delta)) - self._U_psi * self._psi_now(self._env)

    def steering_of(self, u: np.ndarray) -> np.ndarray:
        """The steering angle of ``u~``: ``delta = atan(2 tan(u~ + U_psi psi_k))`` (rad)."""
        return np.arctan(2.0 * np.tan(u + self._U_psi * self._psi_now(self._env)))

    def edge_limit(self, env: gym.Env) -> float:
        """Largest |e_y| (m): both lanes minus half the car's width and the centre line's deviation."""
        veh = env.unwrapped.vehicle
        return self.track.lane_width - float(type(veh).WIDTH) / 2 - self.track.deviation

    def _slip_bound(self, env: gym.Env) -> float:
        """The cap on |u~| (rad): ``max_slip``, within the env's steering range beyond steady
        cornering (``|u~| + |U_psi| max|psi_dot| <= atan(tan(delta_max) / 2)``)."""
        beta = float(np.arctan(0.5 * np.tan(self._steering_range())))
        b = min(self.max_slip, beta - abs(self._U_psi) * self.psi_max(env))
        if b <= 0:
            raise ValueError(f"the steering range leaves no slip beyond steady cornering (|beta| <= {beta:.3f} rad)")
        return b

    def _course_bound(self, env: gym.Env) -> float:
        """The largest physical course angle |e_psi + beta| (rad) in X x U, steady cornering included."""
        steady = (abs(float(self._X_psi[1])) + abs(self._U_psi)) * self.psi_max(env)
        return self.max_heading_error + self._slip_bound(env) + steady

    def frames(self, env: gym.Env) -> int:
        """Simulation frames per action (highway-env checks collisions on each)."""
        cfg = env.unwrapped.config
        return int(cfg["simulation_frequency"]) // int(cfg["policy_frequency"])

    def frame_margin(self, env: gym.Env) -> float:
        """How far (m) the CoG's e_y at a frame between two policy instants can lie outside the
        interval of its e_y at those instants (0 with one frame per action).

        Proof: one action is held for F Euler frames of length ``l = v dt``, each turning the car
        by ``theta = v sin(beta) dt / (L/2)`` (|beta| at most the shield's slip bound): the
        frames' positions lie on a circle of radius ``R = l / (2 sin(theta / 2))`` through both
        instants' positions, so within its sagitta over the chord c <= F l of the chord. e_y is
        1-Lipschitz in the position, and along the straight chord its second derivative is at most
        ``kappa / (1 - kappa e)`` (the distance to a curve of curvature <= kappa, at offsets <= e),
        so it exceeds the interpolation of its end values by at most ``c^2 kappa / (8 (1 - kappa e))``;
        the polyline's projection jump is added for its vertices."""
        F = self.frames(env)
        if F <= 1:
            return 0.0
        cfg = env.unwrapped.config
        v, dt = self.speed(env), 1.0 / float(cfg["simulation_frequency"])
        L = float(type(env.unwrapped.vehicle).LENGTH)
        beta = min(self._slip_bound(env) + abs(self._U_psi) * self.psi_max(env), math.pi / 2)
        ell, c = v * dt, F * v * dt
        theta = v * math.sin(beta) * dt / (L / 2)
        sag = 0.0
        if theta > 0:
            R = ell / (2.0 * math.sin(theta / 2))
            sag = (c * c / 4) / (R + math.sqrt(max(R * R - c * c / 4, 0.0)))
        tr, e = self.track, self.edge_limit(env)
        bend = c * c * tr.kappa_bound / (8.0 * (1.0 - tr.kappa_bound * e))
        return sag + bend + tr.projection_jump(e)

    def frame_tilt(self, env: gym.Env) -> float:
        """How far (rad) the heading error at a frame between two policy instants can lie outside
        the interval of its values at those instants (0 with one frame per action).

        Proof: the car's heading moves by the same amount each frame (a held input), so only the
        road's heading at the foot point departs from the interpolation: each frame advances s by
        between ``a = l cos(course) / (1 + kappa e)`` and ``b = l / (1 - kappa e)``, so after j of F
        frames s lies within ``j (F - j) / F (b - a) <= F (b - a) / 4`` of its interpolation
        (kappa times that in heading), and the heading along s departs from its chord by at most
        ``(F b)^2 max|kappa'| / 8``."""
        F = self.frames(env)
        if F <= 1:
            return 0.0
        cfg = env.unwrapped.config
        ell = self.speed(env) / float(cfg["simulation_frequency"])
        course = self._course_bound(env)
        tr, e = self.track, self.edge_limit(env)
        k = tr.kappa_bound
        a, b = ell * math.cos(min(course, math.pi / 2)) / (1.0 + k * e), ell / (1.0 - k * e)
        return k * F * (b - a) / 4.0 + (F * b) ** 2 * tr.dkappa_max / 8.0

    def shield_boxes(self, env: gym.Env, frame_margin: bool = True) -> tuple[Box, Box]:
        """X over ``[e_y, e~_psi]`` and U over ``u~`` (steady-cornering coordinates). The physical
        slip stays inside the env's range: ``|u~| + |U_psi| max|psi_dot| <= atan(tan(delta_max) / 2)``.
        |e_y| is kept ``frame_margin`` inside the road so that every simulation frame is on it."""
        e = self.edge_limit(env) - (self.frame_margin(env) if frame_margin else 0.0)
        b = self._slip_bound(env)
        return Box([-e, -self.max_heading_error], [e, self.max_heading_error]), Box([-b], [b])

    def state(self, env: gym.Env) -> np.ndarray:
        """``x~ = [e_y, e_psi - X_psi[1] psi_k]`` (m, rad)."""
        s, e_y, head = self._foot_point(env)
        e_psi = wrap_angle(float(env.unwrapped.vehicle.heading) - head)
        return np.array([e_y, e_psi - self._X_psi[1] * self._psi_now(env)])

    def _psi_preview(self, env: gym.Env, n_steps: int) -> np.ndarray:
        """psi_dot_des (rad/s) of the next ``n_steps`` steps: the road's heading change over each
        step's progress ``v ts / (1 - kappa e_y)`` from the car's foot point at its current offset."""
        s, e_y, _ = self._foot_point(env)
        key = (s, e_y, n_steps)
        if key == self._pv_key:
            return self._pv
        pv = self.track.heading_rates(np.array([s]), np.array([e_y]), self.speed(env), self.policy_period(env), n_steps)
        self._pv_key, self._pv = key, pv[0]
        return self._pv

    def preview(self, env: gym.Env, n_steps: int) -> np.ndarray:
        """The shield's preview ``w_j = psi_j - psi_{j+1}`` (rad/s) of the next ``n_steps`` steps."""
        psi = self._psi_preview(env, n_steps + 1)
        return psi[:-1] - psi[1:]

    def residual_previews(self, env: gym.Env) -> np.ndarray:
        """This step's preview entry anchored now and the one anchored a step earlier."""
        now = self.preview(env, 2)
        prev, self._prev_preview = self._prev_preview, now
        return np.array([now[0]] if prev is None else [now[0], prev[1]])

    def psi_max(self, env: gym.Env) -> float:
        """The largest |psi_dot_des| over the track at any offset the shield allows (rad/s)."""
        e, k = self.edge_limit(env), self.track.kappa_bound
        return self.speed(env) * k / (1.0 - k * e)

    def psi_bound(self, env: gym.Env) -> float:
        """The bound Psi (rad/s) on the preview ``w``: the largest |w_j| the preview's own formula
        (``Track.heading_rates``) gives for the entries the schedule sets (j = 0..N+1) from anchors
        every ``PSI_GRID`` m along the track at ``PSI_OFFSETS`` offsets across X, times
        ``PSI_MARGIN`` for the anchors between grid points, rounded up to 0.01. Checked at run time
        too: a preview entry a plan's tail relies on outside Psi is a reported breach."""
        tr, v, ts = self.track, self.speed(env), self.policy_period(env)
        e = self.edge_limit(env)
        key = (self._track_key, v, ts, e, self.horizon)
        if key not in _PSI_BOUNDS:
            s = np.arange(0.0, tr.length, PSI_GRID)
            worst = 0.0
            for off in np.linspace(-e, e, PSI_OFFSETS):
                psi = tr.heading_rates(s, np.full(s.shape, off), v, ts, self.horizon + 3)
                worst = max(worst, float(np.max(np.abs(psi[:, :-1] - psi[:, 1:]))))
            _PSI_BOUNDS[key] = (worst, math.ceil(100.0 * PSI_MARGIN * worst + 1e-9) / 100.0)
        return _PSI_BOUNDS[key][1]

    # ------------------------------------------------------------ the design
    def design(self, env: gym.Env) -> RSCADesign:
        model, D = self._model_and_D(env)
        X, U = self.shield_boxes(env)
        D_box = D if isinstance(D, Box) else Box.symmetric(np.broadcast_to(np.asarray(D, float), (model.n,)))
        bound = self.psi_bound(env)
        w = self.track.lane_width
        refs = {name: frac * w for name, frac in TERMINALS.items()}
        key = cache_key(
            {
                "model": model,
                "D_lb": D_box.lb,
                "D_ub": D_box.ub,
                "X_lb": X.lb,
                "X_ub": X.ub,
                "U": U.ub,
                "psi": bound,
                "refs": refs,
                "band": self.terminal_band,
                "N": self.horizon,
                "R": self.R,
                "ff": self.curvature_feedforward,
            }
        )
        if key not in self._designs:
            half = self.terminal_band / 2

            def regions(zb: Box) -> dict[str, tuple[Box, np.ndarray]]:
                return {
                    name: (Box([c - half, X.lb[1]], [c + half, X.ub[1]]), np.array([c, 0.0]))
                    for name, c in refs.items()
                }

            def attempt(D_try: Box) -> RSCADesign:
                return design_tube_mpc(
                    model,
                    D_try,
                    X,
                    U,
                    regions,
                    psi_bound=(-bound, bound),
                    R=np.array([[self.R]]),
                    horizon=self.horizon,
                    curvature_feedforward=self.curvature_feedforward,
                )

            try:
                self._designs[key] = attempt(D_box)
            except EmptySetError as exc:
                msg = (
                    f"no shield for racetrack-v0 at v = {model.vx} m/s with D = ±{np.round(D_box.ub, 4)} and "
                    f"|psi_dot_des| <= {bound} rad/s: {exc}"
                )
                if isinstance(self.disturbance_bound, str):
                    msg += "; " + _envelope_text(attempt, D_box.ub)
                raise DesignEnvelopeError(msg) from exc
        return self._designs[key]

    # ------------------------------------------------------------ protocol
    def on_reset(self, env: gym.Env, obs, info: dict):
        self.bind(env)
        self._s, self._fp_key, self._prev_preview, self._pv_key = None, None, None, None
        self._car_s, self.ego_breach = None, False
        return obs, info

    def _corridors(self, env: gym.Env, k: int, labels=None):
        design = self._episode_design
        n = self.max_steps + 1
        X, _ = self.shield_boxes(env)
        psi = np.zeros(n)
        m = min(self.horizon + 2, n - k)
        psi[k : k + m] = self.preview(env, m)
        car_len, car_w = self._ego_extent(env)
        c = LaneConstraints(
            road_half_width=float(X.ub[0]) + car_w / 2,
            vehicle_width=car_w,
            max_lateral_rate=1.0,
            max_heading_error=float(X.ub[1]),
            yaw_rate_factor=1.0,
            max_steering=float(design.U.ub[0]),
            epsilon=min(self.terminal_band, float(X.ub[0])),
        )
        car_s, occupancy = self._car_interval(env, k, n), self._occupancy
        if self.frames(env) > 1:
            car_s, occupancy = _over_frames(car_s, occupancy)
        alts = lane_corridors(
            c,
            self.policy_period(env),
            self.speed(env),
            n,
            self._obstacles,
            psi=psi,
            car_length=car_len,
            car_s=car_s,
            occupancy=occupancy,
            labels=labels,
            min_width=float(design.Z_box.ub[0] - design.Z_box.lb[0]),
            state_box=X,
        )
        return alts

    def episode(self, env: gym.Env) -> ShieldEpisode:
        design = self.design(env)
        self._episode_design = design
        self._envelopes = self._vehicle_envelopes(env)
        self._holes = self._hole_obstacles(env)
        fm = self.frame_margin(env)  # the ego's e_y between instants (the obstacles widened by it)
        obstacles = self._holes + [
            Obstacle(float(r), ev.length, ev.y_min - fm, ev.y_max + fm, float(np.mean(ev.speed_range)), ev.speed_range)
            for r, ev in zip(self._rears(env), self._envelopes, strict=True)
        ]
        self._obstacles = obstacles
        self._occupancy = predict_occupancy(obstacles, self.max_steps + 1, self.policy_period(env))
        alts = self._corridors(env, 0)
        self._labels = tuple(a.label for a in alts)
        self.breach = np.zeros(len(obstacles), dtype=bool)
        self._episode = ShieldEpisode(design, alts)
        return self._episode

    def schedule(self, env: gym.Env, k: int):
        """The alternatives with the preview re-anchored at the car and the other vehicles predicted
        again from their observed positions (same labels; each corridor only grows)."""
        if self._episode is None:
            raise RuntimeError("call episode(env) (the wrapper's reset) before schedule(env, k)")
        if len(self._obstacles) > len(self._holes):
            rears = np.concatenate([[o.s for o in self._holes], self._rears(env)])
            self._occupancy, self.breach = refresh_occupancy(
                self._occupancy, self._obstacles, rears, k, self.policy_period(env)
            )
        return self._corridors(env, k, self._labels)

    def exploration_policy(self, env: gym.Env, seed: int) -> RacetrackExploration:
        return RacetrackExploration(self, env, seed)


def _envelope_text(attempt, D: np.ndarray) -> str:
    """The refusal's envelope: the largest D of the proven one's shape with a design, and which
    component limits it (``design_envelope``)."""
    alpha, per = design_envelope(attempt, D)
    names = ("e_y", "e_psi")
    if alpha == 0.0:
        return "no D of its shape down to 1 % of it has a design (smaller caps max_heading_error, max_slip shrink it)"
    limiting = int(np.argmin(per))
    return (
        f"the largest D of its shape with a design is ±{np.round(alpha * D, 5)} ({alpha:.2f} x the proven one); "
        f"{names[limiting]} limits it (its share {per[limiting]:.2f} of the proven with the other at "
        f"{alpha:.2f}); smaller caps max_heading_error, max_slip shrink the residual"
    )
