"""Fail-safe driving in traffic on highway-v0: the ego stays on the road, changes lanes only where
it may, and can always stop before the IDM cars ahead of it in every lane it may touch, on every
simulation frame; its collisions are accounted for by fault (issue 26, step 5). A shield of its
own (``FollowingShield``, ``FollowingWrapper``), not the RSCA: it certifies the agent's
acceleration *and* steering by replaying the ego exactly.

    env = FollowingWrapper(gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}}))

**Why a replay suffices for the ego.** highway-env moves the ego by explicit Euler frames of the
kinematic bicycle, which ``rsca_gym.failsafe.bicycle_frames`` replays with the same numpy
operations, to the bit (tested); only the other cars are uncertain, and they are known as sets
(``IDMTraffic``: highway-env's IDM cars cannot leave their envelopes, with one traffic rule
added: cars do not reverse; IDM reverses a car only when it stands within its jam distance of
the car ahead, and a car seen reversing is a breach).

**The fail-safe manoeuvre** (``failsafe_action``, a function of the ego's state only): brake at
``brake`` m/s² to standstill (``StoppingBrake``), steering the heading to 0 by the step's end (at
most full lock; a step or two at road speeds), then straight once ``|heading| <= HEADING_ZERO``
(slip 0: the heading stays exactly, and the car drifts sideways by at most ``|sin(heading)|``
times the distance it covers, ``straight_stop_band``). Its turning steps are replayed frame by
frame; its straight rest is bounded.

**What is certified** (``FollowingShield.certify``). A *plan* is a step and the fail-safe
manoeuvre after it; its *lanes* are those its footprints touch on any frame (the step's and the
turning steps' frames replayed, the straight rest's band bounded). The ego's *strip* is the lanes
of the plan sent last. At each policy instant the envelopes are refreshed; a car's *path* is the
lateral extent of its footprint now and of the same footprint centred on its target lane (the lane
change it has committed to: highway-env steers it there); the *leaders* of a set of lanes are the
cars whose path overlaps them and whose centre is ahead of the ego's. (A lane change a car has not
committed to yet is not predicted: highway-env's MOBIL may decide one at any frame. A car that
then cuts in where braking cannot clear it is unsafe, below, and at fault.)
An action is sent if its plan's footprints stay on the road (``margin`` m inside its edges), the
manoeuvre keeps every frame's centre distance to every leader of the plan's lanes above
highway-env's own collision test's early exit (the two half diagonals plus the speed times dt),
and every car behind the ego in a lane the plan *enters* (not in the strip) can stop behind the
manoeuvre on its duty (``rsca_gym.failsafe.follower_gap``: braking at ``follower_brake`` after
``follower_reaction`` s at its envelope's acceleration; a lane change in front of a car that
could not is the ego's fault), and, while a car behind in the plan's lanes is already too close to
stop on its duty, the plan is no worse for it than the last plan (``_no_worse``): on every frame
its lower bound on the ego's position along the road stays at or ahead of the last plan's (the
ego does not slow down along the road, by braking or by steering across it, faster than the plan
it was certified with), and its footprint overlaps that car's lateral extent only on frames where
the last plan's did (the ego does not move sideways into its path). Otherwise the shield sends, in this order of preference: the
agent's steering with the largest clear acceleration; straight with the largest clear
acceleration and then the largest clear share of the agent's steering; the fail-safe's steering
with the largest clear acceleration; the fail-safe's own step,
kept in the strip. That last choice is clear at every instant while the leaders stay inside their
envelopes and no car enters the strip ahead: it is the tail of the plan certified one step
earlier, which enters no lane (``rsca_gym.failsafe``'s recursive-feasibility argument; the
manoeuvre depends on the state only and the replay is exact, so its turning steps are the same
frames and its straight rest the same band, checked at a margin of 2 ``CLEAR_MARGIN`` for a new
action and of one for the manoeuvre's own step, which absorbs the band's rounding; the lanes a
plan touches are counted at its margin, so the tail's footprints lie inside the strip at the
smaller one). A car that becomes a leader of the strip (at reset, entering it ahead: MOBIL's lane
change, or seen again after a breach of its envelope) where braking cannot clear it is *unsafe*,
reported (``unsafe_cut_ins``); the fail-safe's step is then sent until braking clears it again,
from when on it is a leader like any other. With ``lane_changes=False`` (or a ``lane`` given)
every plan stays in the strip: the ego keeps its lane.

**At fault** (``FollowingShield.account``). In a collision the ego is at fault when it is moving
(``|v| > STANDSTILL``) and the other car is a leader ahead that braking could clear (it was not
unsafe): the ego could have braked in time and did not; when it reverses into a car behind; or
when the other car is one it entered the lane of without the gap that car's duty needed
(``"unsafe_lane_change"``; the shield never sends such a step, the accounting books it for
unshielded drivers). Otherwise the other car is at fault, and the reason is recorded: ``"standstill"`` (the ego stood
still), ``"rear"`` (the other car's centre is behind the ego's: it drove into the ego, or did not
brake on its duty after the ego entered its lane in front of it),
``"unsafe_cut_in"`` / ``"unsafe_at_reset"`` (it became a leader too close to brake for, and
braking had not cleared it since), ``"breach"`` (it left its envelope: it reversed, or was moved
by another collision), ``"side"`` (it was never a leader at a policy instant: it came
from the side between two instants). The same accounting serves unshielded drivers, so that their
counts stand beside the shielded ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import gymnasium as gym
import numpy as np

from ... import fast
from ...envelopes import Envelope
from ...failsafe import (
    CLEAR_MARGIN,
    STANDSTILL,
    Clearance,
    EgoFrames,
    bicycle_frames,
    clear,
    entry_for,
    failsafe_accelerations,
    follower_gap,
    largest_clear,
    lmap_entry,
    stopping_brake,
    straight_stop_band,
)
from .idm_envelope import IDMPremiseError, IDMTraffic, _straight_road

__all__ = ["HEADING_ZERO", "Collision", "FollowingReport", "FollowingShield", "FollowingWrapper"]

HEADING_ZERO = 1e-6  # rad: the fail-safe steers straight at headings this small (its drift is bounded)
ANYWHERE = "anywhere"  # a region for ``_evaluate``: the footprints are not kept anywhere (uncertified steps)
BISECTIONS = 14  # per search of the largest clear entry: 2^-14 of its range (every entry sent is checked itself)
MAX_TURN_STEPS = 50  # the fail-safe's turning steps replayed at most (it takes 1-3 at road speeds)


def _ego_premises(ego) -> None:
    """The ego must move as ``bicycle_frames`` replays it: highway-env's ``Vehicle`` stepping,
    acting and clipping with ``Vehicle``'s own methods (no subclass or instance overriding them)."""
    from highway_env.vehicle.kinematics import Vehicle

    for name in ("step", "act", "clip_actions", "on_state_update"):
        if name in getattr(ego, "__dict__", {}) or getattr(type(ego), name) is not getattr(Vehicle, name):
            raise IDMPremiseError(
                f"the ego's {name} is not highway-env's Vehicle.{name}: the shield's replay of its frames would not hold"
            )
    if ego.crashed:
        raise IDMPremiseError("the ego is crashed at reset")


@dataclass(frozen=True)
class FollowingReport:
    """One policy instant: the ``[acceleration, steering]`` entries sent (``action``, in [-1, 1]) and
    the agent's (``requested``); ``clipped`` (they differ); ``clear`` (the step sent is clear of
    every leader and keeps the lane: False only after an unsafe cut-in or a breach, when the
    fail-safe's step is sent anyway); the leaders' indices (into
    the other cars), the unsafe cut-ins and envelope breaches seen now; the least gap (m);
    ``ego_breach``: the ego's speed or position is not what the last step's frames replay (an
    impact, or an env changed behind the shield's back: the certificate did not hold)."""

    action: tuple[float, float]
    requested: tuple[float, float]
    clipped: bool
    clear: bool
    leaders: tuple[int, ...]
    unsafe_cut_ins: tuple[int, ...]
    breaches: tuple[int, ...]
    least_gap: float
    ego_breach: bool = False
    lanes: tuple[int, int] = (0, 0)


@dataclass(frozen=True)
class Collision:
    """A collision of the ego: the other car (its index), ``ego_at_fault`` and the ``reason``
    (module docstring), the ego's speed (m/s) and the frame."""

    other: int
    ego_at_fault: bool
    reason: str
    ego_speed: float
    frame: int


@dataclass(frozen=True)
class _Course:
    """Where a plan keeps the ego, from absolute ``frame`` on: a lower bound on its x (m) at every
    frame (``x_lo``, ``(n + 1,)``), then standing at ``x_lo[-1] - creep``; its footprint's lateral
    extent (m, with the plan's margin) on the replayed frames (``y_lo``, ``y_hi``, ``(m + 1,)``),
    then inside ``rest`` (the straight rest's band) on every later frame."""

    frame: int
    x_lo: np.ndarray
    creep: float
    y_lo: np.ndarray
    y_hi: np.ndarray
    rest: tuple[float, float]


@dataclass
class _Books:
    leaders: frozenset[int] = frozenset()
    unsafe: dict[int, str] = field(default_factory=dict)  # leaders braking cannot clear now, and why
    seen: set[int] = field(default_factory=set)  # cars that were leaders at some instant
    ego_crashed: bool = False  # the ego's collision is accounted for
    breached: set[int] = field(default_factory=set)  # cars seen outside their envelope (e.g. reversing)
    expect: np.ndarray | None = None  # the ego's [x, y, heading, speed] the last step's frames replay
    state: np.ndarray | None = None  # the ego's state at the last certify
    strip: tuple[int, int] = (0, 0)  # the lanes (first, last index) the ego's certified plan may touch
    cut: set[int] = field(default_factory=set)  # cars the ego entered the lane of without a safe gap
    sent: tuple[float, float] | None = None  # the entries the last certify chose
    course: _Course | None = None  # where the last plan sent keeps the ego


@dataclass(frozen=True)
class _Now:
    """The cars at a policy instant: centres' x, their footprints' lateral extent, half diagonals,
    speeds (each ``(M,)``), the ego's state, the absolute frame and the lateral extent of each
    car's path (its footprint now and the same footprint centred on the lane highway-env steers it
    to, ``target_lane_index``)."""

    x: np.ndarray
    y_lo: np.ndarray
    y_hi: np.ndarray
    half: np.ndarray
    v: np.ndarray
    state: np.ndarray
    frame: int
    path_lo: np.ndarray  # the lateral extent (m) of the cars' paths: the footprint now and the
    path_hi: np.ndarray  # same footprint centred on its target lane


@dataclass(frozen=True)
class _Plan:
    """A step and the fail-safe after it: its ``Clearance``, the lanes its footprints touch (first,
    last index), the leaders it was cleared of and the followers whose duty it was checked
    against (indices into the other cars)."""

    clearance: Clearance
    lanes: tuple[int, int]
    leaders: tuple[int, ...]
    followers: tuple[int, ...] = ()
    unsafe_followers: tuple[int, ...] = ()
    course: _Course | None = None  # where it keeps the ego, frame by frame


def _extend(values: np.ndarray, then: float, n: int) -> np.ndarray:
    """``values`` followed by ``then`` up to ``n`` entries (cut to ``n``)."""
    out = np.full(n, then, dtype=np.float64)
    k = min(n, len(values))
    out[:k] = values[:k]
    return out


class FollowingShield:
    """Certify the ego's acceleration and steering on highway-v0 (``ContinuousAction``) against the
    IDM cars ahead in the lanes it may touch (module docstring).

    Args:
        brake: the fail-safe's deceleration b (m/s²), at most the action's range (5 on highway-v0).
        lane: a lane strip the ego keeps, as ``(y_lo, y_hi)`` (m), with no lane changes; default
            the road's lanes, starting in the ego's lane at reset.
        lane_changes: let the ego change lanes (when ``lane`` is not given).
        follower_brake: the braking (m/s²) a car behind in a lane the ego enters must be able to
            stop with (its duty); default ``brake``.
        follower_reaction: the time (s) that car may first accelerate at its envelope's limit.
    """

    def __init__(
        self,
        brake: float = 5.0,
        lane: tuple[float, float] | None = None,
        *,
        lane_changes: bool = True,
        follower_brake: float | None = None,
        follower_reaction: float = 0.0,
    ) -> None:
        if not (isinstance(brake, int | float) and math.isfinite(brake) and brake > 0):
            raise ValueError(f"brake must be a finite number > 0 (m/s²), got {brake!r}")
        fb = brake if follower_brake is None else follower_brake
        if not (isinstance(fb, int | float) and math.isfinite(fb) and fb > 0):
            raise ValueError(f"follower_brake must be a finite number > 0 (m/s²), got {follower_brake!r}")
        if not (isinstance(follower_reaction, int | float) and 0 <= follower_reaction < math.inf):
            raise ValueError(f"follower_reaction must be a finite number >= 0 (s), got {follower_reaction!r}")
        self.b, self._lane_arg = float(brake), lane
        self.lane_changes = bool(lane_changes) and lane is None
        self.follower_brake, self.follower_reaction = float(fb), float(follower_reaction)
        self._kernels = fast.kernels()  # the compiled replay, or None: the numpy reference
        self.traffic: IDMTraffic | None = None
        self._books = _Books()
        self._now: _Now | None = None

    # ------------------------------------------------------------ set-up
    def reset(self, env: gym.Env) -> FollowingReport:
        """Read the ego and the cars of the reset ``env``; predict their envelopes; book the leaders
        (those not clear of braking now are unsafe from the start: reported)."""
        u = env.unwrapped
        at = u.action_type
        if type(at).__name__ != "ContinuousAction" or not at.longitudinal or not at.lateral:
            raise ValueError(
                "FollowingShield needs ContinuousAction with acceleration and steering (longitudinal and lateral)"
            )
        _ego_premises(u.vehicle)
        _straight_road(u.road.network)
        lo_a, hi_a = (float(a) for a in at.acceleration_range)
        if not lo_a <= -self.b < 0 < hi_a:
            raise ValueError(f"brake {self.b} m/s² is outside the action's acceleration range [{lo_a}, {hi_a}]")
        self._acc = (lo_a, hi_a)
        sim, pol = int(u.config["simulation_frequency"]), int(u.config["policy_frequency"])
        ego = u.vehicle
        speed_min, speed_max = (float(s) for s in (at.speed_range or (ego.MIN_SPEED, ego.MAX_SPEED)))
        self.frames = EgoFrames(1.0 / sim, sim // pol, speed_min, speed_max)
        stop_frames = math.ceil(max(abs(speed_min), speed_max) / self.b * sim)
        self.traffic = IDMTraffic(stop_frames + 2 * self.frames.frames, no_reversing=True)
        self.traffic.reset(env)
        graph = u.road.network.graph
        self._lane_y = {  # each lane's centre line (m; highway-v0's lanes are straight, heading 0)
            (a, b, i): float(lane.position(0.0, 0.0)[1])
            for a, tos in graph.items()
            for b, lanes in tos.items()
            for i, lane in enumerate(lanes)
        }
        self._lanes, first = self._road_lanes(u)
        self._books = _Books(strip=self._touched_at_reset(ego, first))
        self._brake = stopping_brake(self.b, self.frames, self._acc)
        self._steering = tuple(float(d) for d in at.steering_range)
        lo_d, hi_d = self._steering
        self._straight = entry_for(0.0, lo_d, hi_d)
        if self._steer(self._straight) != 0.0:
            raise ValueError(f"no action entry steers exactly straight in the steering range {self._steering}")
        self._ego_size = (float(ego.LENGTH), float(ego.WIDTH))
        self._half_diag = 0.5 * float(ego.diagonal)
        # the largest slip the turning may use on either side: that of the smaller steering bound
        self._sin_beta_max = math.sin(math.atan(0.5 * math.tan(min(abs(lo_d), abs(hi_d)))))
        self._reaction = math.ceil(self.follower_reaction / self.frames.dt - 1e-9)
        self._a_up = self.traffic.last.limits.acc_max if self.traffic.cars else 0.0
        return self._certify(env, (0.0, self._straight), np.zeros(len(self.traffic.cars), dtype=bool), at_reset=True)

    def _road_lanes(self, u) -> tuple[np.ndarray, int]:
        """The lane strips ``(n, 2)`` (m, sorted) the ego may use and the index of its lane at reset:
        the road's lanes (contiguous), or the one strip ``lane`` the caller gave."""
        if self._lane_arg is not None:
            return np.array([[float(self._lane_arg[0]), float(self._lane_arg[1])]]), 0
        strips = []
        for lane in u.road.network.lanes_list():
            y, w = float(lane.position(0.0, 0.0)[1]), float(lane.width_at(0.0))
            strips.append((y - w / 2, y + w / 2))
        lanes = np.array(sorted(set(strips)))
        if np.any(np.abs(lanes[1:, 0] - lanes[:-1, 1]) > 1e-9):
            raise IDMPremiseError(f"the road's lanes are not contiguous: {lanes.tolist()}")
        y = self._lane_y[tuple(u.vehicle.lane_index)]
        return lanes, int(np.argmin(np.abs(0.5 * (lanes[:, 0] + lanes[:, 1]) - y)))

    def _touched_at_reset(self, ego, first: int) -> tuple[int, int]:
        """The lanes (first, last index) the ego's footprint touches at reset, ``2 CLEAR_MARGIN`` m
        widened (a plan's own margin); the lane ``first`` if it touches none (off the road)."""
        ys, m = ego.polygon()[:, 1], 2 * CLEAR_MARGIN
        touched = np.flatnonzero((self._lanes[:, 1] > float(ys.min()) - m) & (self._lanes[:, 0] < float(ys.max()) + m))
        return (int(touched[0]), int(touched[-1])) if touched.size else (first, first)

    @property
    def lane(self) -> tuple[float, float]:
        """The lateral strip (m) of the lanes the ego's certified plan may touch."""
        i, j = self._books.strip
        return float(self._lanes[i, 0]), float(self._lanes[j, 1])

    def applied(self, entry: float) -> float:
        """The acceleration (m/s²) highway-env applies for the action entry (clipped, ``utils.lmap``)."""
        return self._brake.applied(entry)

    def backup(self, speed: float) -> float:
        """The fail-safe's action entry at ``speed`` (m/s)."""
        return self._brake.entry(speed)

    # ------------------------------------------------------------ the certificate
    def _snapshot(self, env: gym.Env) -> _Now:
        assert self.traffic is not None
        cars = self.traffic.cars
        ys = [car.polygon()[:, 1] for car in cars]
        y_lo, y_hi = np.array([float(y.min()) for y in ys]), np.array([float(y.max()) for y in ys])
        pos = np.array([car.position for car in cars], dtype=np.float64).reshape(-1, 2)
        shift = (
            np.array([self._lane_y.get(car.target_lane_index, p) for car, p in zip(cars, pos[:, 1], strict=True)])
            - pos[:, 1]
        )
        return _Now(
            pos[:, 0].copy(),
            y_lo,
            y_hi,
            np.array([0.5 * float(car.diagonal) for car in cars]),
            np.array([float(car.speed) for car in cars]),
            self._state(env),
            int(env.unwrapped.steps),
            np.minimum(y_lo, y_lo + shift),
            np.maximum(y_hi, y_hi + shift),
        )

    def _in_strip(self, now: _Now, lanes: tuple[int, int], ahead: bool) -> list[int]:
        """Cars whose path (their footprint now, or where their committed lane change takes it)
        overlaps the lanes ``lanes`` and whose centre is ahead of the ego's (``ahead``) or not."""
        y_lo, y_hi = float(self._lanes[lanes[0], 0]), float(self._lanes[lanes[1], 1])
        side = now.x > now.state[0] if ahead else now.x <= now.state[0]
        return [int(i) for i in np.flatnonzero(side & (now.path_hi > y_lo) & (now.path_lo < y_hi))]

    def leaders(self, env: gym.Env) -> list[int]:
        """Indices (into the other cars) of the cars whose path (module docstring) overlaps the ego's
        lane strip and whose centre is ahead of the ego's."""
        return self._in_strip(self._snapshot(env), self._books.strip, ahead=True)

    def _steer(self, entry: float) -> float:
        """The steering angle (rad) highway-env applies for the action entry (``lmap_entry``)."""
        return lmap_entry(entry, *self._steering)

    @staticmethod
    def _state(env: gym.Env) -> np.ndarray:
        ego = env.unwrapped.vehicle
        return np.array([float(ego.position[0]), float(ego.position[1]), float(ego.heading), float(ego.speed)])

    def _half_width(self, heading: np.ndarray) -> np.ndarray:
        """The footprint's lateral half extent (m) at ``heading`` (rad)."""
        L, W = self._ego_size
        return 0.5 * L * np.abs(np.sin(heading)) + 0.5 * W * np.abs(np.cos(heading))

    def failsafe_action(self, state: np.ndarray) -> tuple[float, float]:
        """The fail-safe's ``[acceleration, steering]`` entries at ``state`` ``[x, y, heading, speed]``:
        braking (``StoppingBrake``) and the steering that brings the heading to 0 by the step's end
        (at most full lock), straight once ``|heading| <= HEADING_ZERO`` or the car covers no ground."""
        h, v = float(state[2]), float(state[3])
        a_entry = self.backup(v)
        acc, F, dt = self.applied(a_entry), self.frames.frames, self.frames.dt
        ground = sum(max(v + f * acc * dt, 0.0) for f in range(F)) * dt  # the step's distance, about
        if abs(h) <= HEADING_ZERO or ground <= 1e-6:
            return a_entry, self._straight
        sin_b = max(-self._sin_beta_max, min(self._sin_beta_max, -h * (0.5 * self._ego_size[0]) / ground))
        delta = math.atan(2.0 * math.tan(math.asin(sin_b)))
        return a_entry, entry_for(delta, *self._steering)

    def check(
        self,
        env: gym.Env,
        acceleration: float,
        cars: list[int],
        steering: float = 0.0,
        margin: float = 2 * CLEAR_MARGIN,
    ) -> Clearance:
        """Is a step of ``acceleration`` (m/s²) and ``steering`` (rad), as applied, then the fail-safe
        clear of ``cars``, with the ego's footprint inside its lane strip on every frame
        (``margin`` m inside it)? The step and the fail-safe's steps that turn the heading to 0 are
        replayed exactly (``bicycle_frames``), the straight rest's drift bounded (``straight_stop_band``)."""
        now = self._snapshot(env)
        return self._evaluate(now, acceleration, steering, margin, self._books.strip, cars).clearance

    def _evaluate(
        self,
        now: _Now,
        acceleration: float,
        steering: float,
        margin: float,
        region: tuple[int, int] | str | None,
        cars: list[int] | None = None,
    ) -> _Plan:
        """A step of ``acceleration`` (m/s²) and ``steering`` (rad) and the fail-safe after it: its
        footprints on every frame inside the lanes ``region`` (``None``: the road), ``margin`` m
        inside; ``ANYWHERE``: not checked); clear of ``cars`` (``None``: of the leaders in the lanes it touches, and every
        follower in a lane it enters able to stop on its duty)."""
        assert self.traffic is not None and self.traffic.envelope is not None
        e, state, F, L = self.traffic.envelope, now.state, self.frames.frames, self._ego_size[0]
        strip = self._books.strip

        def refused(reason: str) -> _Plan:
            return _Plan(
                Clearance(False, reason, -math.inf, -1, -1, F, (acceleration,)), strip, tuple(self._books.leaders)
            )

        steps = [bicycle_frames(*state, acceleration, steering, self.frames, L)]
        for _ in range(MAX_TURN_STEPS):  # the fail-safe's turning steps, until it goes straight
            a_e, d_e = self.failsafe_action(steps[-1][-1])
            if d_e == self._straight:
                break
            steps.append(bicycle_frames(*steps[-1][-1], self.applied(a_e), self._steer(d_e), self.frames, L))
        else:
            return refused("lane")
        exact = np.concatenate([steps[0]] + [s[1:] for s in steps[1:]])  # (m + 1, 4): frames 0..m
        end = exact[-1]
        room = e.n_frames - e.column(now.frame)
        xs, vs, _, _ = failsafe_accelerations(
            float(state[0]), float(state[3]), acceleration, self._brake, self.frames, room, self._kernels
        )
        n = xs.shape[0] - 1
        creep = abs(float(vs[-1])) * F * self.frames.dt
        progress = float(xs[-1] - xs[min(F, n)]) + creep
        half = self._half_width(exact[:, 2]) + margin
        foot_lo, foot_hi = exact[:, 1] - half, exact[:, 1] + half  # frames 0..m
        band = [float(np.min(foot_lo[1:])), float(np.max(foot_hi[1:]))]
        rest = (float(foot_lo[-1]), float(foot_hi[-1]))
        if not np.any(vs < -STANDSTILL):  # (a reversing plan is refused by ``clear``)
            y_lo, y_hi = straight_stop_band(float(end[1]), float(end[2]), progress)
            rest = (y_lo - float(half[-1]), y_hi + float(half[-1]))
            band = [min(band[0], rest[0]), max(band[1], rest[1])]
        if region != ANYWHERE:
            lo, hi = (0, len(self._lanes) - 1) if region is None else region
            if not (band[0] >= self._lanes[lo, 0] and band[1] <= self._lanes[hi, 1]):
                return refused("lane")
        touched = np.flatnonzero((self._lanes[:, 1] > band[0]) & (self._lanes[:, 0] < band[1]))
        if touched.size == 0:  # off the road altogether (an uncertified step only)
            return refused("lane")
        lanes = (int(touched[0]), int(touched[-1]))
        leaders = self._in_strip(now, lanes, ahead=True) if cars is None else list(cars)
        idx = np.asarray(leaders, dtype=int)
        sub = Envelope(e.x_lo[idx], e.x_hi[idx], e.v_lo[idx], e.v_hi[idx], e.frame0)
        c = clear(
            state[0], state[3], acceleration, self._brake, self.frames, sub,
            self._half_diag + now.half[idx], now.frame, self._kernels,
        )  # fmt: skip
        x_lo = self._ego_x_lo(exact[:, 0], vs, float(end[2]), exact.shape[0] - 1)
        course = _Course(now.frame, x_lo, creep, foot_lo, foot_hi, rest)
        followers: list[int] = []
        unsafe: list[int] = []
        if cars is None:
            followers, kept = self._behind(now, lanes, strip)
            unsafe = [i for i in followers if not self._duty_ok(now, i, x_lo, vs, creep)]
            blocker = unsafe[0] if unsafe else None
            if c.ok and blocker is None:
                # behind in lanes the ego is in already, and too close to stop on their duty
                close = [i for i in kept if not self._duty_ok(now, i, x_lo, vs, creep)]
                if close and not self._no_worse(course, now, close):
                    blocker = close[0]
            if c.ok and blocker is not None:
                c = replace(c, ok=False, reason="follower", frame=-1, vehicle=blocker)
        return _Plan(c, lanes, tuple(leaders), tuple(followers), tuple(unsafe), course)

    def _duty_ok(self, now: _Now, i: int, x_lo: np.ndarray, vs: np.ndarray, creep: float) -> bool:
        """Can car ``i`` (behind the ego) stop behind the plan of lower positions ``x_lo`` (m) and speeds
        ``vs`` on its duty (``follower_gap``)? Far enough behind it can, by a bound: its duty covers at
        most ``v (R + 1) dt + v² / (2 b_f)`` (v its speed after the R reaction frames) and the ego
        stands at least at its start less its creep."""
        dt, clearance = self.frames.dt, self._half_diag + float(now.half[i])
        v_up = abs(float(now.v[i])) + self._a_up * self._reaction * dt
        reach = clearance + v_up * (self._reaction + 1) * dt + v_up**2 / (2 * self.follower_brake)
        if float(x_lo.min()) - creep - float(now.x[i]) > reach + max(float(np.abs(vs).max()), v_up) * dt + 1.0:
            return True
        gap = follower_gap(
            x_lo, vs, creep, now.x[i], now.v[i], clearance, dt, self.follower_brake, self._reaction, self._a_up
        )
        return gap > CLEAR_MARGIN

    def _no_worse(self, course: _Course, now: _Now, close: list[int]) -> bool:
        """Is the plan ``course`` no worse than the plan sent last for the cars ``close`` (behind the
        ego, too close to stop on their duty)? On every frame from now on where its footprint
        overlaps the lateral extent of such a car's path (``_Now.path_lo``/``path_hi``), the last
        plan's footprint overlapped it too, and this plan's lower bound on x is at or ahead of the
        last plan's (1e-9 m allowed). A car coming from behind along its path that meets this plan
        on a frame then meets the last plan on that frame too: the ego never makes it worse, neither
        by slowing down along the road (braking, or steering across it) nor by moving sideways into
        the car's path; where it is clear of the path it is free."""
        prev = self._books.course
        if prev is None:
            return True
        skip = max(course.frame - prev.frame, 0)  # the last plan started that many frames earlier
        n = max(len(course.x_lo), len(prev.x_lo) - skip, len(course.y_lo), len(prev.y_lo) - skip) + 1
        c_lo, c_hi = now.path_lo[close][None, :], now.path_hi[close][None, :]

        def meets(c: _Course, start: int) -> np.ndarray:  # (n,): its footprint meets a close car's path
            lo, hi = _extend(c.y_lo[start:], c.rest[0], n), _extend(c.y_hi[start:], c.rest[1], n)
            return ((hi[:, None] > c_lo) & (lo[:, None] < c_hi))[1:]

        new, old = meets(course, 0), meets(prev, skip)  # (n - 1, len(close)): frames 1.. from now
        x_new = _extend(course.x_lo, course.x_lo[-1] - course.creep, n)[1:]
        x_old = _extend(prev.x_lo[skip:], prev.x_lo[-1] - prev.creep, n)[1:]
        ahead = (x_new >= x_old - 1e-9)[:, None]
        return not bool(np.any(new & ~(old & ahead)))

    def _behind(self, now: _Now, lanes: tuple[int, int], strip: tuple[int, int]) -> tuple[list[int], list[int]]:
        """The cars behind the ego whose path overlaps a lane of ``lanes``: those overlapping one that
        is not in ``strip`` (the lanes the plan enters: its *followers*), and the others."""
        sel = self._lanes[lanes[0] : lanes[1] + 1]
        meets = (now.path_hi[:, None] > sel[None, :, 0]) & (now.path_lo[:, None] < sel[None, :, 1])  # (M, lanes)
        entered = np.array([not strip[0] <= j <= strip[1] for j in range(lanes[0], lanes[1] + 1)])
        behind = now.x <= now.state[0]
        follows = behind & np.any(meets & entered[None, :], axis=1)
        kept = behind & np.any(meets, axis=1) & ~follows
        return [int(i) for i in np.flatnonzero(follows)], [int(i) for i in np.flatnonzero(kept)]

    def _ego_x_lo(self, x_exact: np.ndarray, vs: np.ndarray, heading: float, m: int) -> np.ndarray:
        """A lower bound (m) on the ego's x at every frame of its plan: the replayed frames' own
        (exact) up to frame ``m``, then the straight rest at ``heading`` from the replayed speeds:
        each frame's step ``v cos(heading) dt`` shrunk by 1e-12 of itself, and 1e-9 m off for the
        sums' rounding."""
        n = vs.shape[0] - 1
        if n <= m:
            return x_exact[: n + 1].copy()
        v = vs[m:n]
        dt = self.frames.dt
        inc = np.where(v >= 0, v * math.cos(heading) * dt * (1 - 1e-12), v * dt * (1 + 1e-12))
        return np.concatenate([x_exact[: m + 1], x_exact[m] + np.cumsum(inc) - 1e-9])

    def certify(self, env: gym.Env, requested) -> FollowingReport:
        """Refresh the envelopes and choose the action ``[acceleration, steering]`` entries to send
        (module docstring)."""
        assert self.traffic is not None
        _, breach = self.traffic.refresh(env)
        return self._certify(env, requested, breach)

    def _search(
        self, now: _Now, want: tuple[float, float], fs: tuple[float, float]
    ) -> tuple[tuple[float, float], _Plan]:
        """The entries to send: the agent's; else its steering with the largest clear acceleration;
        else straight with the largest clear acceleration, then the largest clear share of the
        agent's steering at that acceleration; else the fail-safe's steering with the largest clear
        acceleration; else the fail-safe's entries ``fs``, kept in the current lanes. New actions may touch any lane of the road (``lane_changes``) or only the
        current ones."""
        back, acc = fs[0], self.applied
        region = None if self.lane_changes else self._books.strip
        plans: dict[tuple[float, float], _Plan] = {}

        def plan(a: float, d: float) -> Clearance:
            p = plans[(a, d)] = self._evaluate(now, a, d, 2 * CLEAR_MARGIN, region)
            return p.clearance

        def with_steering(d_entry: float) -> tuple[float, _Plan]:
            d = self._steer(d_entry)
            a_entry, _ = largest_clear(want[0], back, acc, lambda a: plan(a, d), BISECTIONS)
            return a_entry, plans[(acc(a_entry), d)]

        a_entry, p = with_steering(want[1])
        if p.clearance.ok:
            return (a_entry, want[1]), p
        a_entry, p = with_steering(self._straight)
        if not p.clearance.ok and fs[1] != self._straight:
            # the fail-safe's own steering (it straightens the heading), at the largest clear acceleration
            a_fs, p_fs = with_steering(fs[1])
            if p_fs.clearance.ok:
                return (a_fs, fs[1]), p_fs
        if not p.clearance.ok:
            # the fail-safe's step, in the current lanes, re-checked at the margin its certificate one step ago left
            leaders = self._in_strip(now, self._books.strip, ahead=True)
            p = self._evaluate(now, acc(fs[0]), self._steer(fs[1]), CLEAR_MARGIN, self._books.strip, leaders)
            return fs, replace(p, lanes=self._books.strip, leaders=tuple(leaders))
        lo, hi = 0.0, 1.0  # the share of the agent's steering entry (from straight), by bisection
        best = p
        for _ in range(BISECTIONS):
            mid = 0.5 * (lo + hi)
            d = self._steer(self._straight + mid * (want[1] - self._straight))
            plan(acc(a_entry), d)
            pm = plans[(acc(a_entry), d)]
            lo, hi, best = (mid, hi, pm) if pm.clearance.ok else (lo, mid, best)
        return (a_entry, self._straight + lo * (want[1] - self._straight) if lo else self._straight), best

    def _certify(self, env: gym.Env, requested, breach: np.ndarray, at_reset: bool = False) -> FollowingReport:
        req = np.asarray(requested, dtype=np.float64).reshape(-1)
        if req.shape != (2,):  # refused before anything is booked
            raise ValueError(f"the action must be [acceleration, steering] entries, got shape {req.shape}")
        books = self._books
        now = self._now = self._snapshot(env)
        state = now.state
        lead_now = self._in_strip(now, books.strip, ahead=True)
        ego_breach = books.expect is not None and not (
            np.all(np.abs(state[:3] - books.expect[:3]) <= 1e-9) and state[3] == books.expect[3]
        )
        fs = self.failsafe_action(state)
        brake, fs_steer = self.applied(fs[0]), self._steer(fs[1])

        def too_close(i: int) -> bool:  # the fail-safe cannot clear car i (its gap, not the lane)
            c = self._evaluate(now, brake, fs_steer, CLEAR_MARGIN, books.strip, [i]).clearance
            return c.reason in ("gap", "horizon")

        breached = {int(i) for i in np.flatnonzero(breach)}
        books.breached |= breached
        # a car that becomes a leader (or is seen again after a breach, restarted from its
        # observation): can braking clear it? If not, it is unsafe until braking clears it again
        new = [i for i in lead_now if i not in books.leaders or i in breached]
        fresh_unsafe = []
        for i in new:
            if too_close(i):
                books.unsafe[i] = "unsafe_at_reset" if at_reset else "unsafe_cut_in"
                fresh_unsafe.append(i)
        for i in [i for i in books.unsafe if i in lead_now and i not in new]:
            if not too_close(i):  # the gap is restored: a leader like any other
                del books.unsafe[i]
        books.seen |= set(lead_now)
        books.cut &= set(self._in_strip(now, books.strip, ahead=False))  # still behind the ego in its lanes
        if np.all(np.isfinite(req)):
            want = (min(max(float(req[0]), -1.0), 1.0), min(max(float(req[1]), -1.0), 1.0))
            sent, p = self._search(now, want, fs)
        else:  # a NaN or infinite action: the fail-safe's
            p = self._evaluate(now, brake, fs_steer, CLEAR_MARGIN, books.strip, lead_now)
            sent, p = fs, replace(p, lanes=books.strip, leaders=tuple(lead_now))
        books.state, books.sent = state, sent
        self._book(p)
        if not at_reset:  # the frames of the step about to be sent
            self.record_sent(sent)
        c = p.clearance
        return FollowingReport(
            sent,
            (float(req[0]), float(req[1])),
            sent != (float(req[0]), float(req[1])),
            c.ok,
            tuple(lead_now),
            tuple(fresh_unsafe),
            tuple(sorted(breached)),
            c.least_gap,
            bool(ego_breach),
            p.lanes,
        )

    def _book(self, p: _Plan) -> None:
        """The plan about to be sent: its lanes are the strip from now on, its leaders those the next
        instant's cut-ins are told from; a follower it entered the lane of without a safe gap is
        booked (the ego is then at fault if they collide)."""
        books = self._books
        books.strip, books.leaders = p.lanes, frozenset(p.leaders)
        if p.course is not None:
            books.course = p.course
        books.seen |= set(p.leaders)
        books.cut |= set(p.unsafe_followers)

    def record_sent(self, entries) -> None:
        """The ``[acceleration, steering]`` entries sent after the last ``certify`` (its own, unless a
        caller sends others: ``FollowingWrapper(passive=True)``, whose plan is then booked: the
        lanes it touches, its leaders and the followers it enters the lane of unsafely): the next
        ``certify`` checks that the ego is where their frames lead (``ego_breach``)."""
        books = self._books
        if books.state is None:
            raise RuntimeError("call reset and certify first")
        a, d = (float(e) for e in np.asarray(entries, dtype=np.float64).reshape(-1)[:2])
        if (a, d) != books.sent and self._now is not None and math.isfinite(a) and math.isfinite(d):
            self._book(self._touching(self._now, self.applied(a), self._steer(d)))
        end = bicycle_frames(*books.state, self.applied(a), self._steer(d), self.frames, self._ego_size[0])
        books.expect = end[-1].copy()

    def _touching(self, now: _Now, acceleration: float, steering: float) -> _Plan:
        """An uncertified step's plan for the books: the lanes its footprints touch (on or off the
        road), the leaders there and the followers in lanes it enters."""
        return self._evaluate(now, acceleration, steering, 2 * CLEAR_MARGIN, ANYWHERE)

    # ------------------------------------------------------------ accounting
    def account(self, env: gym.Env) -> list[Collision]:
        """The ego's collision in the step just taken (after ``env.step``; once: highway-env's flag
        stays set), each car it involves classified: the crashed cars whose centre is within the
        collision test's reach of the ego's (else the nearest crashed car)."""
        assert self.traffic is not None
        u = env.unwrapped
        ego = u.vehicle
        books = self._books
        if not ego.crashed or books.ego_crashed:  # highway-env's flag stays set: one collision is counted once
            return []
        books.ego_crashed = True
        dt, out, crashed = self.frames.dt, [], [i for i, car in enumerate(self.traffic.cars) if car.crashed]
        for i in crashed:  # crashed cars within the collision test's reach of the ego (+ an impact's push)
            car = self.traffic.cars[i]
            reach = 0.5 * (float(ego.diagonal) + float(car.diagonal)) + max(abs(ego.speed), abs(car.speed)) * dt
            if float(np.linalg.norm(car.position - ego.position)) <= reach + 1.0:
                out.append(self.classify(ego, car, i, int(u.steps)))
        if not out and crashed:  # pushed further: the nearest crashed car
            i = min(crashed, key=lambda j: float(np.linalg.norm(self.traffic.cars[j].position - ego.position)))
            out.append(self.classify(ego, self.traffic.cars[i], i, int(u.steps)))
        return out

    def classify(self, ego, car, i: int, frame: int) -> Collision:
        """At fault or not, and why (module docstring)."""
        speed = float(ego.speed)
        books = self._books
        if abs(speed) <= STANDSTILL:
            reason = "standstill"
        elif float(car.position[0]) < float(ego.position[0]):
            reason = "reversing" if speed < 0 else "unsafe_lane_change" if i in books.cut else "rear"
        elif i in books.unsafe:
            reason = books.unsafe[i]
        elif i in books.breached:
            reason = "breach"
        elif i not in books.seen:
            reason = "side"
        else:
            reason = "at_fault"
        return Collision(i, reason in ("at_fault", "reversing", "unsafe_lane_change"), reason, speed, frame)


class FollowingWrapper(gym.Wrapper):
    """highway-v0 (``ContinuousAction``) behind a ``FollowingShield``: every action passes through
    ``certify``; ``info["shield"]`` holds the report's fields (``action``, ``requested``,
    ``clipped``, ``clear``, ``leaders``, ``unsafe_cut_ins``, ``breaches``, ``least_gap``,
    ``ego_breach``, ``lanes``: the first and last index of the lanes the certified plan may
    touch), ``collisions`` (the ego's collisions this step, by fault) and ``passive``.
    ``passive=True`` sends the agent's actions unchanged and keeps the accounting (what the shield
    would have sent, and who was at fault), for unshielded runs beside shielded ones. Other keyword
    arguments go to ``FollowingShield`` (``lane_changes``, ``follower_brake``, ...)."""

    def __init__(self, env: gym.Env, brake: float = 5.0, *, passive: bool = False, **shield) -> None:
        super().__init__(env)
        self.shield, self.passive = FollowingShield(brake, **shield), bool(passive)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        r = self.shield.reset(self.env)
        info["shield"] = {**r.__dict__, "collisions": [], "passive": self.passive}
        return obs, info

    def step(self, action):
        r = self.shield.certify(self.env, action)
        # float64: float32 would round the certified entries; passive: the agent's action, unchanged
        sent = np.asarray(action, dtype=np.float64) if self.passive else np.array(r.action, dtype=np.float64)
        if self.passive:
            self.shield.record_sent(sent)
        obs, reward, terminated, truncated, info = self.env.step(sent)
        info["shield"] = {**r.__dict__, "collisions": self.shield.account(self.env), "passive": self.passive}
        return obs, reward, terminated, truncated, info
