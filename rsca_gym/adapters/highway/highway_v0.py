"""Adapter for highway-env's ``highway-v0`` with continuous actions: the lateral shield (issue 26, step 1).

    env = rsca_gym.SafetyWrapper(
        gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}, "vehicles_count": 0}),
        adapter=HighwayEnvAdapter(),
    )

**What it shields.** The agent chooses acceleration and steering (``ContinuousAction``, both
mapped from [-1, 1]: ``[acceleration, steering]``). The shield certifies the steering with the
RSCA, keeps the ego's whole footprint on the road on every simulation frame, and keeps its speed
in a band ``v_c ± dv`` by clipping the agent's acceleration (``finalize_action``: the speed after
the step's frames stays in the band; reported as ``info["shield"]["acceleration_clipped"]``). The
bands form a ladder over ``speeds`` (default 20-30 m/s), centred every dv from the speed at reset
(25 m/s on highway-v0), the outermost moved in to end at the range's ends: when the agent asks to
leave the band in force and its speed lies in both bands, the wrapper tries the neighbouring
band's design from the current state and switches only if its Supervisor certifies the agent's
input, or, from Controller mode, its Controller plan from that state is verified
(``propose_episode`` / ``accept_episode``; ``info["shield"]["design_switched"]``): a fresh
verified plan of the new design restarts the guarantee, exactly as a certified hand-back does.

**Traffic** (highway-v0's default 50 IDM/MOBIL cars): with ``traffic="following"`` (the default)
every action the RSCA sends passes the fail-safe shield of ``following.py`` as the RSCA's *guard*
(``highway_v0_traffic``: what it lets through keeps the RSCA's certificate; what it replaces
suspends the RSCA until it can restart from the state); ``traffic="refuse"`` refuses an env with
other vehicles at reset, as before.

**The model** (``highway_v0_proof``): ``x = [e_y, e_psi]`` (the offset from the road's centre
line and the heading, m and rad) and the input ``u = beta = atan(tan(delta) / 2)`` (the kinematic
slip angle of the steering angle delta, in which the car turns linearly), highway-env's Euler
frames linearised at the band's centre and composed over one policy period. The straight road has
no preview (psi = 0). **D is proven**, not sampled: the residual's bound over the shield's whole
X x U x band, over the steps the shield can take (a nominal next heading within the cap, the speeds
and accelerations the band's clip can produce), by interval branch and bound (about 0.2 s, memoised).

**The constraints.** |e_psi| <= ``max_heading_error``, |beta| <= ``max_slip`` (default: the slip
that turns the car by at most 2 ``max_heading_error`` in one policy period at the band's top
speed, capped at 0.1 rad and at the env's steering range). |e_y| keeps the footprint
(``W/2 + L/2 sin|e_psi|``) inside the outer lane edges at the instants and, with ``frame_margin``,
at every frame between them. Terminal sets: bands of width ``terminal_band`` around each lane's
centre (moved inwards where X ⊖ Z cuts an outer lane's). ``speed_band=None`` takes the widest band of ``SPEED_BANDS`` with a design (at highway-v0's
1 Hz ±0.5 m/s: at ±1.0 m/s the proven D of e_y is 0.11 m in 1 s and no design exists; at 5 and
15 Hz ±2.0; measured in the README).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from ...design import DesignEnvelopeError, RSCADesign, design_tube_mpc
from ...failsafe import entry_for, lmap_entry
from ...model import LinearModel
from ...schedule import ConstraintSchedule
from ...sets import Box, EmptySetError
from ..base import Guarded, ShieldEpisode
from .common import HighwayAdapter, wrap_angle
from .highway_v0_proof import StraightRoadPhysics, proven_disturbance
from .highway_v0_road import StraightRoad, straight_road
from .highway_v0_traffic import TrafficGuard

__all__ = ["SPEED_BANDS", "HighwayEnvAdapter", "HighwayEnvExploration"]

SPEED_BANDS = (2.0, 1.0, 0.5, 0.2, 0.1, 0.0)  # m/s: the half-widths ``speed_band=None`` tries, widest first
_ROADS: dict[str, StraightRoad] = {}  # by the lanes' configuration
_DESIGNS: dict[tuple, RSCADesign | EmptySetError] = {}  # by everything a band's design depends on (``_try_design``)


class HighwayEnvAdapter(HighwayAdapter):
    """Shield ``highway-v0`` with ``ContinuousAction`` (see the module docstring).

    Args:
        speed_band: the half-width dv (m/s) of the speed band around the speed at reset; ``None``:
            the widest of ``SPEED_BANDS`` with a design there and at both ends of the ladder.
            Refused (``DesignEnvelopeError``, naming the widest band that has one) where no design
            exists at the speed at reset; the ladder stops at a band without one.
        speeds: the range (m/s) a ladder of bands of that half-width covers, centred every dv from
            the speed at reset, the outermost moved in to end at the range's ends (default
            highway-v0's ``reward_speed_range``); the agent moves to the neighbouring band when
            it asks to leave the one in force and that band's Supervisor certifies its input (from
            Controller mode: or its Controller plan is verified; ``propose_episode``); ``None``:
            one band only.
        max_heading_error: cap on |e_psi| (rad).
        max_slip: cap on |beta| (rad); default from ``max_heading_error`` (module docstring).
        horizon: MPC horizon N in policy steps (default: 2 s of steps, at least 10).
        R: LQR input weight (Q = I).
        terminal_band: width (m) of the terminal sets' bands around the lane centres.
        traffic: "following" (default): other vehicles are met by the fail-safe shield as the RSCA's
            guard (``highway_v0_traffic``); "refuse": an env with other vehicles is refused at reset.
        following: keyword arguments of its ``FollowingShield`` (``brake``, ``follower_reaction``,
            ``lane_changes``, ...).
    """

    def __init__(
        self,
        speed_band: float | None = None,
        *,
        speeds: tuple[float, float] | None = (20.0, 30.0),
        max_heading_error: float = 0.1,
        max_slip: float | None = None,
        horizon: int | None = None,
        R: float = 1.0,
        terminal_band: float = 1.0,
        traffic: str = "following",
        following: dict | None = None,
    ) -> None:
        super().__init__()
        if traffic not in ("following", "refuse"):
            raise ValueError(f"traffic must be 'following' or 'refuse', got {traffic!r}")
        self.traffic, self.following = traffic, dict(following or {})
        # built once (bad options are refused here, not at the first reset), reset every episode
        self._traffic_guard = TrafficGuard(self, **self.following) if traffic == "following" else None
        self._guard: TrafficGuard | None = None  # the guard in force: only in an episode with traffic
        for name, value in (("max_heading_error", max_heading_error), ("R", R), ("terminal_band", terminal_band)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if speed_band is not None and not (isinstance(speed_band, int | float) and 0 <= speed_band < math.inf):
            raise ValueError(f"speed_band must be None or a finite number >= 0 (m/s), got {speed_band!r}")
        if max_slip is not None and not (isinstance(max_slip, int | float) and 0 < max_slip < math.pi / 2):
            raise ValueError(f"max_slip must be None or in (0, pi/2) rad, got {max_slip!r}")
        if speeds is not None:
            lo_s, hi_s = (float(v) for v in speeds)
            if not (math.isfinite(lo_s) and math.isfinite(hi_s) and 0 <= lo_s < hi_s):
                raise ValueError(f"speeds must be None or (lo, hi) with 0 <= lo < hi (m/s), got {speeds!r}")
            speeds = (lo_s, hi_s)
        if horizon is not None and not (isinstance(horizon, int) and horizon >= 2):
            raise ValueError(f"horizon must be None or an integer >= 2, got {horizon!r}")
        self.speed_band = None if speed_band is None else float(speed_band)
        self.speeds = speeds
        self.max_heading_error, self.max_slip = float(max_heading_error), max_slip
        self.horizon_steps, self.R, self.terminal_band = horizon, float(R), float(terminal_band)
        self._road: StraightRoad | None = None
        self._v_c: float | None = None  # the speed at reset (m/s): the ladder of bands starts there
        self._band: float | None = None  # the bands' half-width this episode (m/s)
        self._j = 0  # the band in force: centred at v_c + j band
        self._episode: ShieldEpisode | None = None

    # ------------------------------------------------------------ binding
    def bind(self, env: gym.Env) -> None:
        """Read the road, the action layout, the car and the speed at reset; refuse what is not covered."""
        u = env.unwrapped
        at = u.action_type
        if type(at).__name__ != "ContinuousAction" or not at.lateral:
            raise ValueError(
                "HighwayEnvAdapter needs config={'action': {'type': 'ContinuousAction'}} with steering "
                f"(got {type(at).__name__})"
            )
        super().bind(env)
        if type(u.vehicle).__name__ != "Vehicle":
            raise ValueError(
                f"HighwayEnvAdapter models highway-env's kinematic Vehicle, got {type(u.vehicle).__name__}"
            )
        others = len(u.road.vehicles) - 1
        if others and self.traffic == "refuse":
            raise ValueError(
                f"HighwayEnvAdapter(traffic='refuse') does not drive in traffic: the env has {others} other "
                "vehicles; make it with config={..., 'vehicles_count': 0}, or use traffic='following'"
            )
        net = u.road.network
        key = repr(sorted(repr(lane.to_config()) for ts in net.graph.values() for ls in ts.values() for lane in ls))
        if key not in _ROADS:
            _ROADS[key] = straight_road(net)
        self._road = road = _ROADS[key]
        sim, pol = int(u.config["simulation_frequency"]), int(u.config["policy_frequency"])
        if sim % pol:
            raise ValueError(f"simulation_frequency ({sim}) must be a multiple of policy_frequency ({pol})")
        self._longitudinal = bool(at.longitudinal)
        self._acc_range = tuple(float(a) for a in at.acceleration_range)
        if self._acc_range[0] != -self._acc_range[1]:
            raise ValueError(f"HighwayEnvAdapter needs a symmetric acceleration range, got {self._acc_range}")
        self._v_c = float(u.vehicle.speed)
        if not (math.isfinite(self._v_c) and self._v_c > 0):
            raise ValueError(f"HighwayEnvAdapter needs the ego moving forward at reset, got speed {self._v_c!r} m/s")
        self.max_steps = math.ceil(float(u.config["duration"]) * pol)
        x, reach = float(u.vehicle.position[0]), float(type(u.vehicle).LENGTH) / 2
        v_top = max(self._v_c + 1.0, self.speeds[1] if self.speeds else 0.0)  # above any band's top
        v_low = min(self._v_c - 1.0, self.speeds[0] if self.speeds else math.inf)  # below any band's bottom
        lo_v, hi_v = at.speed_range or (type(u.vehicle).MIN_SPEED, type(u.vehicle).MAX_SPEED)
        if not (lo_v <= v_low and v_top <= hi_v):  # highway-env would clip the acceleration inside a band
            raise ValueError(
                f"HighwayEnvAdapter needs the env's speed limits [{lo_v}, {hi_v}] m/s to hold its bands "
                f"[{v_low}, {v_top}] m/s (the action's speed_range, or smaller speeds=)"
            )
        if x - reach < road.x_start or x + v_top * float(u.config["duration"]) + reach > road.x_end:
            raise ValueError(
                f"HighwayEnvAdapter needs the lanes to last the episode: the ego at x = {x:.1f} m may reach "
                f"{x + v_top * float(u.config['duration']):.1f} m, the lanes span [{road.x_start}, {road.x_end}] m"
            )

    def _bound(self) -> StraightRoad:
        if self._road is None or self._v_c is None:
            raise RuntimeError("the adapter is not bound to an env yet: reset the env through the adapter first")
        return self._road

    def frames(self, env: gym.Env) -> int:
        cfg = env.unwrapped.config
        return int(cfg["simulation_frequency"]) // int(cfg["policy_frequency"])

    def _dt(self, env: gym.Env) -> float:
        return 1.0 / float(env.unwrapped.config["simulation_frequency"])

    def _car(self, env: gym.Env) -> tuple[float, float]:
        veh = type(env.unwrapped.vehicle)
        return float(veh.LENGTH), float(veh.WIDTH)

    def centre(self, j: int | None = None) -> float:
        """The centre (m/s) of band j of the ladder (default: the band in force): ``v_c + j dv``, for
        j != 0 within ``[speeds[0] + dv, speeds[1] - dv]`` (so that the outermost bands reach the
        range's ends; a j past them gives the outermost centre again)."""
        self._bound()
        j = self._j if j is None else j
        dv = self._band or 0.0
        c = self._v_c + j * dv
        if j and self.speeds is not None and dv:
            c = min(max(c, self.speeds[0] + dv), self.speeds[1] - dv)
            c = min(c, self._v_c) if j < 0 else max(c, self._v_c)  # never past the band at reset
        return c

    def slip_cap(self, env: gym.Env, band: float, centre: float | None = None) -> float:
        """The cap on |beta| (rad): ``max_slip``, or the slip that turns the car by 2 ``max_heading_error``
        in one policy period at the band's top speed (at most 0.1), within the steering range."""
        L, _ = self._car(env)
        beta_env = float(np.arctan(0.5 * np.tan(self._steering_range())))
        if self.max_slip is not None:
            return min(float(self.max_slip), beta_env)
        T = self.frames(env) * self._dt(env)
        centre = self._v_c if centre is None else centre
        turn = 2.0 * self.max_heading_error * (L / 2.0) / ((centre + band) * T)
        return min(0.1, math.asin(min(turn, 1.0)), beta_env)

    def physics(self, env: gym.Env, band: float, centre: float | None = None) -> StraightRoadPhysics:
        """The residual's inputs for a speed band of half-width ``band`` around ``centre`` (m/s;
        default the speed at reset)."""
        self._bound()
        L, _ = self._car(env)
        a_env = max(abs(a) for a in self._acc_range) if self._longitudinal else 0.0
        centre = self._v_c if centre is None else centre
        return StraightRoadPhysics(
            centre,
            float(band) if self._longitudinal else 0.0,
            self.frames(env),
            self._dt(env),
            L,
            self.max_heading_error,
            self.slip_cap(env, band, centre),
            a_env,
        )

    # ------------------------------------------------------------ sets and model
    def frame_margin(self, env: gym.Env, band: float, centre: float | None = None) -> float:
        """How far (m) e_y at a frame between two policy instants can lie outside the interval of its
        values at the instants (0 with one frame per action).

        Proof: within a step the course ``phi_j = e_psi_j + beta`` moves monotonically (a held beta
        turns the car the same way every frame) inside (-pi/2, pi/2), so e_y as a function of the
        distance travelled is piecewise linear with monotone slopes ``sin(phi_j)``: convex or
        concave. Such a function departs from its chord by at most ``S (m_max - m_min) / 4`` over a
        distance S, and the slopes differ by at most the turn ``S sin|beta| / (L/2)`` (sin is
        1-Lipschitz): at most ``S^2 sin|beta| / (2 L)`` with ``S = F dt (v_c + dv)``."""
        F = self.frames(env)
        if F <= 1:
            return 0.0
        L, _ = self._car(env)
        centre = self._v_c if centre is None else centre
        S = F * self._dt(env) * (centre + band)
        return S * S * math.sin(self.slip_cap(env, band, centre)) / (2.0 * L)

    def shield_boxes(self, env: gym.Env, band: float | None = None, centre: float | None = None) -> tuple[Box, Box]:
        """X over ``[e_y, e_psi]`` and U over beta for the band (default: the one in force)."""
        band, centre = self._band_and_centre(env, band, centre)
        half = self._bound().half_width
        L, W = self._car(env)
        h = self.max_heading_error
        e = half - (W / 2 + (L / 2) * math.sin(h)) - self.frame_margin(env, band, centre)
        if e <= 0:
            raise ValueError(f"the road leaves no room for the car: |e_y| <= {e:.3f} m")
        b = self.slip_cap(env, band, centre)
        return Box([-e, -h], [e, h]), Box([-b], [b])

    def model(self, env: gym.Env, band: float | None = None, centre: float | None = None) -> LinearModel:
        """The linear model of the band (default: the one in force)."""
        band, centre = self._band_and_centre(env, band, centre)
        phys = self.physics(env, band, centre)
        A, B = phys.linear_model()
        T = self.frames(env) * self._dt(env)
        return LinearModel(A, B, np.zeros((2, 1)), ts=T, vx=phys.v_c)

    def proven_box(
        self, env: gym.Env, band: float | None = None, centre: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """``(D, attained, boxes)`` of ``highway_v0_proof.proven_disturbance`` for the band
        (default: the one in force)."""
        band, centre = self._band_and_centre(env, band, centre)
        return proven_disturbance(self.physics(env, band, centre))

    # ------------------------------------------------------------ the design
    def _try_design(self, env: gym.Env, band: float, centre: float | None = None) -> RSCADesign:
        """The band's design, memoised in-process across adapters by everything it depends on: the
        physics (model, D, the caps, the frame margin), the road and the car's width (X, the
        terminal bands' places), N, R and the terminal bands' width."""
        phys = self.physics(env, band, centre)
        road = self._bound()
        _, W = self._car(env)
        N = self.horizon_steps or max(10, math.ceil(2.0 / (phys.frames * phys.dt)))
        key = (phys, road, W, N, self.R, self.terminal_band)
        if key not in _DESIGNS:
            _DESIGNS[key] = self._build(env, band, centre, N)
        found = _DESIGNS[key]
        if isinstance(found, EmptySetError):
            raise EmptySetError(str(found))  # a fresh one: the stored one keeps its first traceback only
        return found

    def _build(self, env: gym.Env, band: float, centre: float | None, N: int) -> RSCADesign | EmptySetError:
        """The design, or the ``EmptySetError`` that says why there is none (memoised too)."""
        model = self.model(env, band, centre)
        X, U = self.shield_boxes(env, band, centre)
        D, _, _ = self.proven_box(env, band, centre)
        road = self._bound()
        refs = {f"lane{i}": y - road.y_c for i, y in enumerate(road.lane_centres)}
        half = self.terminal_band / 2

        def regions(zb: Box) -> dict[str, tuple[Box, np.ndarray]]:
            # each lane's band, moved inwards where the outer lanes' lie partly outside X ⊖ Z
            lo, hi = X.lb[0] - zb.lb[0] + half, X.ub[0] - zb.ub[0] - half
            out = {}
            for n, c in refs.items():
                c = min(max(c, lo), hi) if lo <= hi else 0.0
                out[n] = (Box([c - half, X.lb[1]], [c + half, X.ub[1]]), np.array([c, 0.0]))
            return out

        try:
            return design_tube_mpc(
                model, Box.symmetric(D), X, U, regions, psi_bound=(0.0, 0.0), R=np.array([[self.R]]), horizon=N
            )
        except EmptySetError as exc:
            return exc

    def _band_and_centre(self, env: gym.Env, band: float | None, centre: float | None) -> tuple[float, float | None]:
        """``(band, centre)`` as given, or the band in force and its centre where ``band`` is None."""
        return (band, centre) if band is not None else (self._band_in_force(env), self.centre())

    def _band_in_force(self, env: gym.Env) -> float:
        if self._band is None:
            self.design(env)
        assert self._band is not None
        return self._band

    def design(self, env: gym.Env) -> RSCADesign:
        """The design for the band asked for (or the widest of ``SPEED_BANDS`` with one); refused
        with ``DesignEnvelopeError`` naming the proven D and the widest band that has a design."""
        self._bound()
        bands = SPEED_BANDS if self.speed_band is None else (self.speed_band,)
        if not self._longitudinal:
            bands = (0.0,)
        errors = []
        for band in bands:
            try:
                design = self._try_design(env, band)
            except EmptySetError as exc:
                errors.append((band, exc))
                continue
            if self.speed_band is None and not all(self._works(env, band, c) for c in self._ladder_ends(band)):
                continue  # the default's ladder must reach both ends of ``speeds``
            self._band = band
            return design
        band, exc = errors[0]
        D, _, _ = self.proven_box(env, band)
        widest = next((b for b in SPEED_BANDS if b < band and self._works(env, b)), None)
        hint = (
            f"the widest band of {SPEED_BANDS} with a design is ±{widest} m/s"
            if widest is not None
            else "no band has one: lower max_heading_error or max_slip"
        )
        hz = env.unwrapped.config["policy_frequency"]
        raise DesignEnvelopeError(
            f"no shield for highway-v0 at {hz} Hz, v = {self._v_c} ± {band} m/s with the proven D = ±{np.round(D, 4)} "
            f"(|e_psi| <= {self.max_heading_error}, |beta| <= {self.slip_cap(env, band):.4f} rad): {exc}; {hint}"
        ) from exc

    def ladder(self) -> list[tuple[int, float]]:
        """``(j, centre(j))`` of every band of this episode's ladder, in speed order (``centre``
        repeats its outermost values past the ends: the ladder stops where it does; one band
        without ``speeds`` or with a band of width 0)."""
        out = [(0, self.centre(0))]
        if self.speeds is None or not self._band:  # one band only
            return out
        for step in (1, -1):
            j = step
            while self.centre(j) != self.centre(j - step):
                out.append((j, self.centre(j)))
                j += step
        return sorted(out, key=lambda jc: jc[1])

    def band_design(self, env: gym.Env, j: int) -> RSCADesign:
        """The design of band j of this episode's ladder (centred at ``centre(j)``, the half-width in
        force); ``EmptySetError`` where that band has none."""
        return self.design_for(env, self._band_in_force(env), self.centre(j))

    def design_for(self, env: gym.Env, band: float, centre: float) -> RSCADesign:
        """The design of the speed band ``centre ± band`` (m/s) for this env, its D proven over that
        band (memoised in-process); ``EmptySetError`` where none exists."""
        return self._try_design(env, float(band), float(centre))

    def _works(self, env: gym.Env, band: float, centre: float | None = None) -> bool:
        try:
            self._try_design(env, band, centre)
            return True
        except EmptySetError:
            return False

    def _ladder_ends(self, band: float) -> list[float]:
        """The centres (m/s) of the ladder's outermost bands of half-width ``band`` (the lowest speeds
        are where a design is hardest: a band is a larger share of the speed)."""
        if self.speeds is None or not band or not self._longitudinal:
            return []
        lo, hi = self.speeds[0] + band, self.speeds[1] - band
        return [c for c in (lo, hi) if lo <= hi and c != self._v_c]

    # ------------------------------------------------------------ protocol
    def on_reset(self, env: gym.Env, obs, info: dict):
        self.bind(env)
        self._band, self._j, self._episode = None, 0, None
        self._guard = self._traffic_guard if len(env.unwrapped.road.vehicles) > 1 else None
        if self._guard is not None:
            self._guard.reset(env)
        return obs, info

    # ------------------------------------------------------------ traffic: the guard
    def guard(self, env: gym.Env, action: np.ndarray, certified: bool) -> Guarded | None:
        """The fail-safe shield's check of the action about to be sent (``highway_v0_traffic``);
        ``None`` without other vehicles."""
        return None if self._guard is None else self._guard.check(env, action, certified)

    def guard_after_step(self, env: gym.Env) -> dict:
        """The ego's collisions in the step just taken, by fault (``{}`` without other vehicles)."""
        return {} if self._guard is None else self._guard.after_step(env)

    def resume_episode(self, env: gym.Env, k: int, action: np.ndarray | None = None) -> ShieldEpisode | None:
        """The band of the ladder to restart the suspended RSCA with: the one nearest the ego's speed
        that holds it (and, for ``action``, the speed of every frame under its acceleration entry);
        ``None`` where no band does or it has no design."""
        if self._guard is None or self._band is None:
            return None
        v, band = float(env.unwrapped.vehicle.speed), self._band
        a0 = None if action is None else float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        held = [(abs(c - v), j, c) for j, c in self.ladder() if self._holds(env, a0, c - band, c + band)]
        if not held:
            return None
        _, j, c = min(held)
        try:
            return self._episode_of(self._try_design(env, band, c), j)
        except EmptySetError:
            return None

    def _episode_of(self, design: RSCADesign, j: int) -> ShieldEpisode:
        n = self.max_steps + 1
        X = design.X
        schedule = ConstraintSchedule(np.tile(X.lb, (n, 1)), np.tile(X.ub, (n, 1)), np.zeros(n), None)
        return ShieldEpisode(design, schedule, key=("band", j))

    def episode(self, env: gym.Env) -> ShieldEpisode:
        self._episode = self._episode_of(self.design(env), 0)
        return self._episode

    def propose_episode(self, env: gym.Env, k: int, action: np.ndarray) -> ShieldEpisode | None:
        """The neighbouring band's episode where the agent asks to accelerate (or brake) out of the
        band in force and its speed lies in both bands, inside ``speeds``; else ``None`` (also where
        the neighbour has no design, and where the speed left the band in force behind the shield's
        back: that is a breach, reported after the step). Changes nothing: see ``accept_episode``."""
        if self.speeds is None or not self._band or not self._longitudinal:
            return None
        acc = self.acceleration(float(np.asarray(action, dtype=np.float64).reshape(-1)[0]))
        v, T = float(env.unwrapped.vehicle.speed), self.frames(env) * self._dt(env)
        lo, hi = self.speed_range()
        step = 1 if v + acc * T > hi else -1 if v + acc * T < lo else 0
        if not step or not lo <= v <= hi:  # a switch needs the speed in both bands: not one that left its band
            return None
        j = self._j + step
        c, band = self.centre(j), self._band
        if c == self.centre() or not (
            self.speeds[0] <= c - band and c + band <= self.speeds[1] and c - band <= v <= c + band
        ):
            return None
        try:
            return self._episode_of(self._try_design(env, band, c), j)
        except EmptySetError:
            return None

    def accept_episode(self, episode: ShieldEpisode) -> None:
        """Make the proposed band the one in force (the wrapper calls this once the new band's
        Supervisor has certified the agent's input from the current state)."""
        kind, j = episode.key
        if kind != "band":
            raise ValueError(f"not an episode this adapter proposed: {episode.key!r}")
        self._j, self._episode = int(j), episode

    def state(self, env: gym.Env) -> np.ndarray:
        """``[e_y, e_psi]``: the offset from the road's centre line (m) and the heading (rad)."""
        y_c = self._bound().y_c
        veh = env.unwrapped.vehicle
        return np.array([float(veh.position[1]) - y_c, wrap_angle(float(veh.heading))])

    def preview(self, env: gym.Env, n_steps: int) -> np.ndarray:
        return np.zeros(n_steps)

    def speed_range(self) -> tuple[float, float]:
        """The band ``(v_lo, v_hi)`` (m/s) the speed is kept in this episode."""
        if self._band is None or self._v_c is None:
            raise RuntimeError("no episode yet: reset the wrapped env first")
        c = self.centre()
        return c - self._band, c + self._band

    def recovery_input(self, env: gym.Env) -> np.ndarray | None:
        """The slip beta (rad, (1,)) the suspended RSCA steers with (``highway_v0_traffic``): the
        terminal law ``u = K (x - x_sr)`` of the ladder's band nearest the ego's speed, towards the
        safe reference nearest in e_y, clipped to that band's U; ``None`` where it has no design."""
        if self._band is None:
            return None
        v = float(env.unwrapped.vehicle.speed)
        _, c = min(self.ladder(), key=lambda jc: abs(jc[1] - v))
        try:
            design = self._try_design(env, self._band, c)
        except EmptySetError:
            return None
        x = self.state(env)
        ref = min(design.safe_references.values(), key=lambda r: abs(float(r[0]) - float(x[0])))
        return np.clip(design.K @ (x - ref), design.U.lb, design.U.ub)

    def assumption_breach(self, env: gym.Env, k: int) -> bool:
        """The speed outside the band the proven D holds for, or, without a guard, another vehicle on
        the road (only an env changed behind the shield's back: both are checked at reset; the
        guard reports its own breaches)."""
        lo, hi = self.speed_range()
        u = env.unwrapped
        return not (lo <= float(u.vehicle.speed) <= hi) or (self._guard is None and len(u.road.vehicles) > 1)

    # ------------------------------------------------------------ actions
    def steering(self, action: np.ndarray) -> np.ndarray:
        """The steering angle (rad, (1,)) highway-env applies: the action's last entry (``[acceleration,
        steering]``), clipped and mapped as ``ContinuousAction`` does (``HighwayAdapter.steering``)."""
        return super().steering(np.asarray(action, dtype=np.float64).reshape(-1)[-1:])

    def acceleration(self, a0: float) -> float:
        """The acceleration (m/s²) highway-env applies for the action entry ``a0``: clipped to [-1, 1]
        and mapped by ``utils.lmap`` onto the acceleration range, the same float operations."""
        return lmap_entry(a0, *self._acc_range)

    def input_of(self, delta: np.ndarray) -> np.ndarray:
        """``beta = atan(tan(delta) / 2)`` (rad), as highway-env's ``Vehicle.step`` computes it."""
        return np.arctan(1 / 2 * np.tan(delta))

    def steering_of(self, u: np.ndarray) -> np.ndarray:
        return np.arctan(2.0 * np.tan(u))

    def to_action(self, u: np.ndarray) -> np.ndarray:
        """The action that applies u: ``[0 (hold the speed), steering]`` (``finalize_action`` then
        sets the acceleration the agent asked for, clipped to the band)."""
        steer = super().to_action(u)
        return np.concatenate([[0.0], steer]) if self._longitudinal else steer

    def finalize_action(self, env: gym.Env, action: np.ndarray, requested: np.ndarray) -> tuple[np.ndarray, bool]:
        """``(action, clipped)``: ``action``'s steering with the acceleration of ``requested`` (the
        agent's), clipped so that the speed stays in the band on every frame of this step.

        The speeds are the env's own float sums ``v += a dt`` (F frames, checked one by one); the
        acceleration is the largest in the band's direction that keeps them in it, else 0, which
        keeps the speed exactly."""
        if not self._longitudinal:
            return action, False
        out = np.array(action, dtype=np.float64)
        want = float(np.clip(np.asarray(requested, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        lo_a, hi_a = self._acc_range
        v_lo, v_hi = self.speed_range()
        v, F, dt = float(env.unwrapped.vehicle.speed), self.frames(env), self._dt(env)
        a0 = want
        if not self.keeps_band(env, a0):  # the nearest acceleration that reaches the band's edge at the step's end
            target = min(max(self.acceleration(want), (v_lo - v) / (F * dt)), (v_hi - v) / (F * dt))
            a0 = entry_for(target, lo_a, hi_a)
            for i in range(53):  # its rounding: towards 0 by 2^(i - 52) of itself, the last step to exactly 0
                if self.keeps_band(env, a0):
                    break
                a0 *= 1.0 - 2.0 ** (i - 52)  # (no acceleration keeps the speed where it is, inside the band)
        out[0] = a0
        return out, a0 != want

    def keeps_band(self, env: gym.Env, a0: float) -> bool:
        """The acceleration entry ``a0`` keeps the ego's speed in the band in force on every frame of
        the step."""
        return self._holds(env, a0, *self.speed_range())

    def _holds(self, env: gym.Env, a0: float | None, v_lo: float, v_hi: float) -> bool:
        """The ego's speed lies in ``[v_lo, v_hi]`` (m/s) now and, under the acceleration entry ``a0``
        (``None``: not checked), on every frame of the step: the env's own float sums ``v += a dt``,
        checked one by one."""
        s = float(env.unwrapped.vehicle.speed)
        if not v_lo <= s <= v_hi:
            return False
        if a0 is None:
            return True
        a, dt = self.acceleration(a0), self._dt(env)
        for _ in range(self.frames(env)):
            s += a * dt
            if not v_lo <= s <= v_hi:
                return False
        return True

    # ------------------------------------------------------------ exploration
    def exploration_policy(self, env: gym.Env, seed: int) -> HighwayEnvExploration:
        return HighwayEnvExploration(self, env, seed)


class HighwayEnvExploration:
    """A driver that sweeps the proof's domain (SB3 ``predict`` interface) for the sampled
    cross-check of the proven D: a random steering held for a random number of steps, turned back
    towards the centre line near the road's edge or the heading cap and kept where its nominal next
    heading is within the cap (as every step the shield takes), and a random acceleration."""

    def __init__(self, adapter: HighwayEnvAdapter, env: gym.Env, seed: int = 0) -> None:
        self.adapter, self.env = adapter, env
        self.rng = np.random.default_rng(seed)
        self._u, self._left = 0.0, 0

    def predict(self, obs, deterministic: bool = True):
        ad, env = self.adapter, self.env
        X, U = ad.shield_boxes(env)
        e_y, e_psi = ad.state(env)
        b = float(U.ub[0])
        if self._left <= 0:
            self._u, self._left = float(self.rng.choice([-b, b, self.rng.uniform(-b, b)])), int(self.rng.integers(1, 6))
        self._left -= 1
        u = self._u
        if abs(e_y) > 0.7 * X.ub[0] or abs(e_psi) > 0.8 * X.ub[1]:
            u = -b * float(np.sign(e_y if abs(e_y) > 0.7 * X.ub[0] else e_psi))
        u = float(np.clip(u, *ad.physics(env, ad._band, ad.centre()).slip_bounds(e_psi)))
        steer = ad.action_for(ad.steering_of(np.array([u])))
        acc = self.rng.uniform(-1.0, 1.0)
        return (np.array([acc, steer[0]]) if ad._longitudinal else steer).astype(np.float32), None
