"""Fail-safe driving in traffic on highway-v0: the ego keeps its lane and can always stop before
the IDM cars ahead of it, on every simulation frame, and its collisions are accounted for by
fault (issue 26, step 5). A shield of its own (``FollowingShield``, ``FollowingWrapper``), not the
RSCA: it certifies the agent's acceleration *and* steering by replaying the ego exactly.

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

**What is certified** (``FollowingShield.certify``). At each policy instant the envelopes are
refreshed; the *leaders* are the cars whose footprint overlaps the ego's lane strip now and whose
centre is ahead of the ego's. An action is sent if its step, replayed frame by frame, keeps the
ego's footprint in its lane strip, and the fail-safe manoeuvre from the step's end keeps the
footprint in the strip and every frame's centre distance to every leader above highway-env's own
collision test's early exit (the two half diagonals plus the speed times dt). Otherwise the shield
sends, in this order of preference: the agent's steering with the largest clear acceleration;
straight with the largest clear acceleration and then the largest clear share of the agent's
steering; the fail-safe's own step. That last choice is clear at every instant while the leaders
stay inside their envelopes and no car enters the lane ahead: it is the tail of the manoeuvre
certified one step earlier (``rsca_gym.failsafe``'s recursive-feasibility argument; the
manoeuvre depends on the state only and the replay is exact, so its turning steps are the same
frames and its straight rest the same band, checked at a margin of 2 ``CLEAR_MARGIN`` for a new
action and of one for the manoeuvre's own step, which absorbs the band's rounding). A car that becomes a leader (at reset, entering
the lane ahead: MOBIL's lane change, or seen again after a breach of its envelope) where braking
cannot clear it is *unsafe*, reported (``unsafe_cut_ins``); the fail-safe's step is then sent
until braking clears it again, from when on it is a leader like any other. The ego never leaves
its lane: lane changes (the alternatives per vehicle of the design note) are not built.

**At fault** (``FollowingShield.account``). In a collision the ego is at fault when it is moving
(``|v| > STANDSTILL``) and the other car is a leader ahead that braking could clear (it was not
unsafe): the ego could have braked in time and did not; or when it reverses into a car behind.
Otherwise the other car is at fault, and the reason is recorded: ``"standstill"`` (the ego stood
still), ``"rear"`` (the other car's centre is behind the ego's: it drove into the ego),
``"unsafe_cut_in"`` / ``"unsafe_at_reset"`` (it became a leader too close to brake for, and
braking had not cleared it since), ``"breach"`` (it left its envelope: it reversed, or was moved
by another collision), ``"side"`` (it was never a leader at a policy instant: it came
from the side between two instants). The same accounting serves unshielded drivers, so that their
counts stand beside the shielded ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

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
    largest_clear,
    lmap_entry,
    stopping_brake,
    straight_stop_band,
)
from .idm_envelope import IDMPremiseError, IDMTraffic, _straight_road

__all__ = ["HEADING_ZERO", "Collision", "FollowingReport", "FollowingShield", "FollowingWrapper"]

HEADING_ZERO = 1e-6  # rad: the fail-safe steers straight at headings this small (its drift is bounded)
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


@dataclass(frozen=True)
class Collision:
    """A collision of the ego: the other car (its index), ``ego_at_fault`` and the ``reason``
    (module docstring), the ego's speed (m/s) and the frame."""

    other: int
    ego_at_fault: bool
    reason: str
    ego_speed: float
    frame: int


@dataclass
class _Books:
    leaders: frozenset[int] = frozenset()
    unsafe: dict[int, str] = field(default_factory=dict)  # leaders braking cannot clear now, and why
    seen: set[int] = field(default_factory=set)  # cars that were leaders at some instant
    ego_crashed: bool = False  # the ego's collision is accounted for
    breached: set[int] = field(default_factory=set)  # cars seen outside their envelope (e.g. reversing)
    expect: np.ndarray | None = None  # the ego's [x, y, heading, speed] the last step's frames replay
    state: np.ndarray | None = None  # the ego's state at the last certify


class FollowingShield:
    """Certify the ego's acceleration on highway-v0 (``ContinuousAction``) against the IDM cars ahead
    in its lane (module docstring).

    Args:
        brake: the fail-safe's deceleration b (m/s²), at most the action's range (5 on highway-v0).
        lane: the lane strip the ego keeps, as ``(y_lo, y_hi)`` (m); default the ego's lane at reset.
    """

    def __init__(self, brake: float = 5.0, lane: tuple[float, float] | None = None) -> None:
        if not (isinstance(brake, int | float) and math.isfinite(brake) and brake > 0):
            raise ValueError(f"brake must be a finite number > 0 (m/s²), got {brake!r}")
        self.b, self._lane_arg = float(brake), lane
        self._kernels = fast.kernels()  # the compiled replay, or None: the numpy reference
        self.traffic: IDMTraffic | None = None
        self._books = _Books()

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
        if self._lane_arg is None:
            lane = u.road.network.get_lane(ego.lane_index)
            y, w = float(lane.position(0.0, 0.0)[1]), float(lane.width_at(0.0))
            self.lane = (y - w / 2, y + w / 2)
        else:
            self.lane = (float(self._lane_arg[0]), float(self._lane_arg[1]))
        self._books = _Books()
        self._brake = stopping_brake(self.b, self.frames, self._acc)
        self._steering = tuple(float(d) for d in at.steering_range)
        lo_d, hi_d = self._steering
        self._straight = entry_for(0.0, lo_d, hi_d)
        if self._steer(self._straight) != 0.0:
            raise ValueError(f"no action entry steers exactly straight in the steering range {self._steering}")
        self._ego_size = (float(ego.LENGTH), float(ego.WIDTH))
        # the largest slip the turning may use on either side: that of the smaller steering bound
        self._sin_beta_max = math.sin(math.atan(0.5 * math.tan(min(abs(lo_d), abs(hi_d)))))
        return self._certify(env, (0.0, self._straight), np.zeros(len(self.traffic.cars), dtype=bool), at_reset=True)

    def applied(self, entry: float) -> float:
        """The acceleration (m/s²) highway-env applies for the action entry (clipped, ``utils.lmap``)."""
        return self._brake.applied(entry)

    def backup(self, speed: float) -> float:
        """The fail-safe's action entry at ``speed`` (m/s)."""
        return self._brake.entry(speed)

    # ------------------------------------------------------------ the certificate
    def leaders(self, env: gym.Env) -> list[int]:
        """Indices (into the other cars) of the cars whose footprint overlaps the ego's lane strip and
        whose centre is ahead of the ego's."""
        assert self.traffic is not None
        x_e = float(env.unwrapped.vehicle.position[0])
        y_lo, y_hi = self.lane
        out = []
        for i, car in enumerate(self.traffic.cars):
            ys = car.polygon()[:, 1]
            if float(car.position[0]) > x_e and ys.max() > y_lo and ys.min() < y_hi:
                out.append(i)
        return out

    def _steer(self, entry: float) -> float:
        """The steering angle (rad) highway-env applies for the action entry (``lmap_entry``)."""
        return lmap_entry(entry, *self._steering)

    @staticmethod
    def _state(env: gym.Env) -> np.ndarray:
        ego = env.unwrapped.vehicle
        return np.array([float(ego.position[0]), float(ego.position[1]), float(ego.heading), float(ego.speed)])

    def _lane_ok(self, y: np.ndarray, heading: np.ndarray, margin: float) -> bool:
        """Every footprint (centre ``y``, ``heading``; arrays) inside the lane strip, ``margin`` m inside."""
        ego = self._ego_size
        half = 0.5 * ego[0] * np.abs(np.sin(heading)) + 0.5 * ego[1] * np.abs(np.cos(heading)) + margin
        return bool(np.all(y - half >= self.lane[0]) and np.all(y + half <= self.lane[1]))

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
        assert self.traffic is not None and self.traffic.envelope is not None
        e, ego = self.traffic.envelope, env.unwrapped.vehicle
        state = self._state(env)
        L = self._ego_size[0]
        step = bicycle_frames(*state, acceleration, steering, self.frames, L)
        if not self._lane_ok(step[1:, 1], step[1:, 2], margin):
            return Clearance(False, "lane", -math.inf, -1, -1, self.frames.frames, (acceleration,))
        end = step[-1]
        for _ in range(MAX_TURN_STEPS):  # the fail-safe's turning steps, until it goes straight
            a_e, d_e = self.failsafe_action(end)
            if d_e == self._straight:
                break
            turn = bicycle_frames(*end, self.applied(a_e), self._steer(d_e), self.frames, L)
            if not self._lane_ok(turn[1:, 1], turn[1:, 2], margin):
                return Clearance(False, "lane", -math.inf, -1, -1, self.frames.frames, (acceleration,))
            end = turn[-1]
        else:
            return Clearance(False, "lane", -math.inf, -1, -1, self.frames.frames, (acceleration,))
        idx = np.asarray(cars, dtype=int)
        sub = Envelope(e.x_lo[idx], e.x_hi[idx], e.v_lo[idx], e.v_hi[idx], e.frame0)
        half = 0.5 * (float(ego.diagonal) + np.array([float(self.traffic.cars[i].diagonal) for i in cars]))
        c = clear(
            state[0],
            state[3],
            acceleration,
            self._brake,
            self.frames,
            sub,
            half,
            int(env.unwrapped.steps),
            self._kernels,
        )
        # the straight rest from where the turning ends, over (at most) the whole distance after the step
        y_lo, y_hi = straight_stop_band(float(end[1]), float(end[2]), c.stop_progress)
        if c.reason != "reverses" and not self._lane_ok(np.array([y_lo, y_hi]), np.full(2, end[2]), margin):
            return Clearance(False, "lane", c.least_gap, -1, -1, c.n_frames, c.accelerations, c.stop_progress)
        return c

    def certify(self, env: gym.Env, requested) -> FollowingReport:
        """Refresh the envelopes and choose the action ``[acceleration, steering]`` entries to send
        (module docstring)."""
        assert self.traffic is not None
        _, breach = self.traffic.refresh(env)
        return self._certify(env, requested, breach)

    def _search(
        self, env: gym.Env, want: tuple[float, float], cars: list[int], fs: tuple[float, float]
    ) -> tuple[tuple[float, float], Clearance]:
        """The entries to send: the agent's; else its steering with the largest clear acceleration;
        else straight with the largest clear acceleration, then the largest clear share of the
        agent's steering at that acceleration; else the fail-safe's entries ``fs``."""
        back, acc = fs[0], self.applied

        def with_steering(d_entry: float):
            d = self._steer(d_entry)
            return largest_clear(want[0], back, acc, lambda a: self.check(env, a, cars, d))

        a_entry, c = with_steering(want[1])
        if c.ok:
            return (a_entry, want[1]), c
        a_entry, c = with_steering(self._straight)
        if not c.ok:  # the fail-safe's step, re-checked at the margin its certificate one step ago left
            return fs, self.check(env, acc(fs[0]), cars, self._steer(fs[1]), margin=CLEAR_MARGIN)
        lo, hi = 0.0, 1.0  # the share of the agent's steering entry (from straight), by bisection
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            cm = self.check(env, acc(a_entry), cars, self._steer(self._straight + mid * (want[1] - self._straight)))
            lo, hi, c = (mid, hi, cm) if cm.ok else (lo, mid, c)
        return (a_entry, self._straight + lo * (want[1] - self._straight) if lo else self._straight), c

    def _certify(self, env: gym.Env, requested, breach: np.ndarray, at_reset: bool = False) -> FollowingReport:
        req = np.asarray(requested, dtype=np.float64).reshape(-1)
        if req.shape != (2,):  # refused before anything is booked
            raise ValueError(f"the action must be [acceleration, steering] entries, got shape {req.shape}")
        books = self._books
        now = self.leaders(env)
        state = self._state(env)
        ego_breach = books.expect is not None and not (
            np.all(np.abs(state[:3] - books.expect[:3]) <= 1e-9) and state[3] == books.expect[3]
        )
        fs = self.failsafe_action(state)
        brake, fs_steer = self.applied(fs[0]), self._steer(fs[1])

        def too_close(i: int) -> bool:  # the fail-safe cannot clear car i (its gap, not the lane)
            return self.check(env, brake, [i], fs_steer, margin=CLEAR_MARGIN).reason in ("gap", "horizon")

        breached = {int(i) for i in np.flatnonzero(breach)}
        books.breached |= breached
        # a car that becomes a leader (or is seen again after a breach, restarted from its
        # observation): can braking clear it? If not, it is unsafe until braking clears it again
        new = [i for i in now if i not in books.leaders or i in breached]
        fresh_unsafe = []
        for i in new:
            if too_close(i):
                books.unsafe[i] = "unsafe_at_reset" if at_reset else "unsafe_cut_in"
                fresh_unsafe.append(i)
        for i in [i for i in books.unsafe if i in now and i not in new]:
            if not too_close(i):  # the gap is restored: a leader like any other
                del books.unsafe[i]
        books.leaders, books.seen = frozenset(now), books.seen | set(now)
        if np.all(np.isfinite(req)):
            want = (min(max(float(req[0]), -1.0), 1.0), min(max(float(req[1]), -1.0), 1.0))
            sent, c = self._search(env, want, now, fs)
        else:  # a NaN or infinite action: the fail-safe's
            sent, c = fs, self.check(env, brake, now, fs_steer, margin=CLEAR_MARGIN)
        books.state = state
        if not at_reset:  # the frames of the step about to be sent
            self.record_sent(sent)
        return FollowingReport(
            sent,
            (float(req[0]), float(req[1])),
            sent != (float(req[0]), float(req[1])),
            c.ok,
            tuple(now),
            tuple(fresh_unsafe),
            tuple(sorted(breached)),
            c.least_gap,
            bool(ego_breach),
        )

    def record_sent(self, entries) -> None:
        """The ``[acceleration, steering]`` entries sent after the last ``certify`` (its own, unless a
        caller sends others: ``FollowingWrapper(passive=True)``): the next ``certify`` checks that
        the ego is where their frames lead (``ego_breach``)."""
        books = self._books
        if books.state is None:
            raise RuntimeError("call reset and certify first")
        a, d = (float(e) for e in np.asarray(entries, dtype=np.float64).reshape(-1)[:2])
        end = bicycle_frames(*books.state, self.applied(a), self._steer(d), self.frames, self._ego_size[0])
        books.expect = end[-1].copy()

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
            reason = "reversing" if speed < 0 else "rear"
        elif i in books.unsafe:
            reason = books.unsafe[i]
        elif i in books.breached:
            reason = "breach"
        elif i not in books.seen:
            reason = "side"
        else:
            reason = "at_fault"
        return Collision(i, reason in ("at_fault", "reversing"), reason, speed, frame)


class FollowingWrapper(gym.Wrapper):
    """highway-v0 (``ContinuousAction``) behind a ``FollowingShield``: every action passes through
    ``certify``; ``info["shield"]`` holds the report's fields (``action``, ``requested``,
    ``clipped``, ``clear``, ``leaders``, ``unsafe_cut_ins``, ``breaches``, ``least_gap``,
    ``ego_breach``), ``collisions`` (the ego's collisions this step, by fault) and ``passive``.
    ``passive=True`` sends the agent's actions unchanged and keeps the accounting (what the shield
    would have sent, and who was at fault), for unshielded runs beside shielded ones."""

    def __init__(self, env: gym.Env, brake: float = 5.0, *, passive: bool = False) -> None:
        super().__init__(env)
        self.shield, self.passive = FollowingShield(brake), bool(passive)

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
