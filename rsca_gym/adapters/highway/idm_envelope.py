"""The frame limits highway-env's IDM/MOBIL cars obey on a straight road, read from their classes,
and their longitudinal envelopes (``rsca_gym.envelopes``) on highway-v0 (issue 26, step 4).

**What every frame of an ``IDMVehicle`` obeys** (highway-env 1.12's ``IDMVehicle.act``,
``ControlledVehicle.steering_control``, ``Vehicle.clip_actions`` and ``Vehicle.step``; the
premises are checked on each car's class, ``IDMPremiseError`` otherwise):

1. *Acceleration.* ``act`` clips the IDM/MOBIL acceleration to ``±ACC_MAX`` (6 m/s²);
   ``clip_actions`` then only pulls it towards ``[MIN_SPEED, MAX_SPEED]`` (±40 m/s) outside that
   range. A crashed car does not act; ``clip_actions`` sets its steering to 0 and its acceleration
   to ``-speed``. Whatever the car ahead does, the shielded car included: the bound does not
   depend on IDM's inputs.
2. *Heading.* On a lane of heading 0 the heading reference is ``clip(arcsin(.), ±pi/4)``, and the
   heading moves towards it by ``v sin(beta) / (LENGTH / 2) dt``, at most ``KP_HEADING dt |err|``
   with ``err = ref - heading`` (``sin(beta)`` is ``LENGTH KP_HEADING err / (2 v)`` clipped to
   ±1 and then by the steering clip, both of which only shrink it, and ``v`` over
   ``not_zero(v)`` is in [0, 1]). With ``KP_HEADING dt <= 1`` (5/15 at 15 Hz) the heading never
   passes its reference, so ``|heading| <= max(|heading_0|, pi/4)`` on every later frame, while
   ``|heading_0| <= 3 pi / 4`` (``wrap_to_pi`` of ``err`` is then ``err`` itself).
3. *Course* (the velocity's angle, ``heading + beta``). Always ``|beta| <= arctan(tan(MAX_STEERING_ANGLE) / 2)``
   (0.714 rad). At speeds ``v >= LENGTH KP_HEADING pi / 4`` (19.63 m/s) and ``|heading| <= pi/4``:
   ``|err| <= pi/2`` and ``sin|beta| <= (2/pi) |err| <= sin|err|``, so ``beta`` has ``err``'s sign and
   at most its size: the course lies between the heading and the reference, ``|course| <= pi/4``.

With 1-3, ``rsca_gym.envelopes.predict_envelope`` bounds each car's position along x and its speed
on every frame, and ``along_half_extent`` its footprint along x. What is *not* bounded here: a
collision between two other cars (highway-env moves both by an impact), which leaves the envelope
and is reported as a breach; and the lateral position (MOBIL's lane changes): step 4's lane-change
envelope, not built.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ... import fast
from ...envelopes import CourseBound, Envelope, FrameLimits, predict_envelope, refresh_envelope

__all__ = [
    "EnvelopeAudit",
    "IDMPremiseError",
    "IDMTraffic",
    "along_half_extent",
    "audit_envelopes",
    "idm_course_bound",
    "idm_envelopes",
    "idm_frame_limits",
]

ANGLE_MARGIN = 1e-9  # rad added to every angle bound (libm's sin/arcsin/arctan round by ulps)


class IDMPremiseError(ValueError):
    """A car whose class does not obey the frame limits this module derives (another controller)."""


def _premises(vehicle) -> None:
    from highway_env.vehicle.behavior import IDMVehicle
    from highway_env.vehicle.controller import ControlledVehicle
    from highway_env.vehicle.kinematics import Vehicle

    cls = type(vehicle)
    same = {
        "act": (IDMVehicle, "act"),
        "steering_control": (ControlledVehicle, "steering_control"),
        "clip_actions": (Vehicle, "clip_actions"),
    }
    for name in (*same, "step", "acceleration", "change_lane_policy", "follow_road"):
        if name in getattr(vehicle, "__dict__", {}):  # an instance's own method would not be its class's
            raise IDMPremiseError(
                f"this {cls.__name__} has its own {name}: its frames are not bounded by this envelope"
            )
    for name, (owner, attr) in same.items():
        if getattr(cls, name, None) is not getattr(owner, attr):
            raise IDMPremiseError(
                f"{cls.__name__}.{name} is not {owner.__name__}.{attr}: its frames are not bounded by this envelope"
            )
    if (
        not issubclass(cls, IDMVehicle)
        or cls.step is not IDMVehicle.step
        or super(IDMVehicle, vehicle).step.__func__ is not Vehicle.step
    ):
        raise IDMPremiseError(f"{cls.__name__} does not step as highway-env's IDMVehicle")


def _straight_road(network) -> None:
    from highway_env.road.lane import StraightLane

    for lanes in (ls for ts in network.graph.values() for ls in ts.values()):
        for lane in lanes:
            if not isinstance(lane, StraightLane) or float(lane.heading) != 0.0:
                raise IDMPremiseError("the IDM envelope needs straight lanes of heading 0 (highway-v0's road)")


def idm_frame_limits(vehicles, dt: float) -> FrameLimits:
    """The limits every frame of ``vehicles`` (highway-env IDM cars) obeys at frame length ``dt`` (s)."""
    vehicles = list(vehicles)
    for v in vehicles:
        _premises(v)
    if vehicles:
        _straight_road(vehicles[0].road.network)
    for v in vehicles:
        if not float(v.KP_HEADING) * dt <= 1.0:
            raise IDMPremiseError(f"KP_HEADING dt = {v.KP_HEADING * dt:.3g} > 1: the heading can pass its reference")
    if not vehicles:
        return FrameLimits(dt, 0.0, 0.0, 0.0)
    # read from each car, as highway-env's methods do (``self.ACC_MAX``: an instance may override
    # its class); the widest speed range is sound (a car's own clip only pulls harder towards it)
    return FrameLimits(
        dt,
        max(float(v.ACC_MAX) for v in vehicles),
        min(float(v.MIN_SPEED) for v in vehicles),
        max(float(v.MAX_SPEED) for v in vehicles),
    )


def idm_course_bound(vehicles) -> tuple[CourseBound, np.ndarray]:
    """``(course bound, heading bound (M,) rad)`` of each car from its heading now (lanes of heading 0;
    module docstring, 2-3): the heading stays within ``max(|heading|, pi/4)``; the course within
    pi/4 at speeds >= ``LENGTH KP_HEADING pi / 4``, within the heading bound + the largest slip below."""
    fast, c_fast, c_slow, h_bound = [], [], [], []
    for v in vehicles:
        h = abs(float(v.heading))
        beta_max = math.atan(math.tan(float(v.MAX_STEERING_ANGLE)) / 2.0)
        if h < 0.75 * math.pi:
            th = max(h, math.pi / 4) + ANGLE_MARGIN
            slow = math.cos(min(th + beta_max + ANGLE_MARGIN, math.pi))
            quick = math.cos(math.pi / 4 + ANGLE_MARGIN) if h <= math.pi / 4 else slow
        else:  # the heading may wrap: nothing is known about the course
            th, slow, quick = math.inf, -1.0, -1.0
        fast.append(float(v.LENGTH) * float(v.KP_HEADING) * math.pi / 4)
        c_fast.append(quick)
        c_slow.append(slow)
        h_bound.append(th)
    return CourseBound(np.array(fast), np.array(c_fast), np.array(c_slow)), np.array(h_bound)


def along_half_extent(length: float, width: float, heading_bound: float) -> float:
    """The largest half extent along x (m) of a ``length`` x ``width`` rectangle whose heading is
    within ``heading_bound`` (rad) of the x axis: ``L/2 |cos h| + W/2 |sin h|``, at most the half diagonal."""
    diag = 0.5 * math.hypot(length, width)
    if heading_bound >= math.atan2(width, length):
        return diag
    return 0.5 * length * math.cos(heading_bound) + 0.5 * width * math.sin(heading_bound)


def idm_envelopes(vehicles, n_frames: int, dt: float, frame0: int = 0) -> Envelope:
    """The longitudinal envelopes of highway-env IDM cars observed now (their centres' x and speeds),
    over ``n_frames`` frames of ``dt`` s from absolute frame ``frame0``."""
    obs = _Observation.of(list(vehicles), dt)
    return predict_envelope(
        obs.x, obs.speed, n_frames, obs.limits, obs.course, crashed=obs.crashed, course_cos=obs.cc, frame0=frame0
    )


@dataclass(frozen=True)
class _Observation:
    """One reading of the cars: their limits (premises checked), course and heading bounds, x (m),
    speed (m/s), crashed flag and the cosine of their heading (a crashed car's course)."""

    limits: FrameLimits
    course: CourseBound
    heading_bound: np.ndarray
    x: np.ndarray
    speed: np.ndarray
    crashed: np.ndarray
    cc: np.ndarray

    @classmethod
    def of(cls, vehicles: list, dt: float) -> _Observation:
        limits = idm_frame_limits(vehicles, dt)
        course, heading_bound = idm_course_bound(vehicles)
        return cls(
            limits,
            course,
            heading_bound,
            np.array([float(v.position[0]) for v in vehicles]),
            np.array([float(v.speed) for v in vehicles]),
            np.array([bool(v.crashed) for v in vehicles], dtype=bool),
            np.array([math.cos(float(v.heading)) for v in vehicles]),
        )


class IDMTraffic:
    """Every other car's longitudinal envelope over the next ``n_frames`` simulation frames, predicted
    at ``reset`` and refreshed at every policy instant (``refresh``: the subset property, and the
    cars observed outside their envelope). Frames are numbered by highway-env's own frame counter
    (``env.unwrapped.steps``). A change of the set of other cars is refused (``IDMPremiseError``):
    an envelope is only known for the cars it was predicted for. ``no_reversing``: assume the traffic
    rule that cars do not reverse (speeds >= 0; not implied by IDM, which reverses a car that stands
    within its jam distance of the car ahead): a car seen reversing is then a breach."""

    def __init__(self, n_frames: int, *, no_reversing: bool = False) -> None:
        if not (isinstance(n_frames, int) and n_frames >= 1):
            raise ValueError(f"n_frames must be an integer >= 1, got {n_frames!r}")
        self.n_frames = n_frames
        self.speed_floor = 0.0 if no_reversing else -math.inf
        self._kernels = fast.kernels()  # the compiled recurrence, or None: the numpy reference
        self.envelope: Envelope | None = None
        self.last: _Observation | None = None  # the reading the envelope was last predicted from
        self._cars: list = []

    @property
    def cars(self) -> list:
        """The other cars, in the order of the envelope's rows."""
        return self._cars

    def _cars_and_frame(self, env):
        ego = env.unwrapped.vehicle
        cars = [v for v in env.unwrapped.road.vehicles if v is not ego]
        return cars, int(env.unwrapped.steps)

    def reset(self, env) -> Envelope:
        """Predict from the cars of the reset ``env`` (premises checked)."""
        self._cars, frame = self._cars_and_frame(env)
        o = self.last = _Observation.of(self._cars, 1.0 / env.unwrapped.config["simulation_frequency"])
        self.envelope = predict_envelope(
            o.x,
            o.speed,
            self.n_frames,
            o.limits,
            o.course,
            crashed=o.crashed,
            course_cos=o.cc,
            frame0=frame,
            speed_floor=self.speed_floor,
            kernels=self._kernels,
        )
        return self.envelope

    def refresh(self, env) -> tuple[Envelope, np.ndarray]:
        """Predict again from the cars now and intersect with the previous envelope; returns the
        envelope and ``breach (M,)``, the cars observed outside the previous one."""
        if self.envelope is None or self.last is None:
            raise RuntimeError("call reset(env) before refresh(env)")
        cars, frame = self._cars_and_frame(env)
        if len(cars) != len(self._cars) or any(a is not b for a, b in zip(cars, self._cars, strict=True)):
            raise IDMPremiseError(
                "the other vehicles changed between two policy instants: no envelope for the new ones"
            )
        # the premises and limits read again: a car's class or constants edited since are not missed
        o = self.last = _Observation.of(cars, self.last.limits.dt)
        self.envelope, breach = refresh_envelope(
            self.envelope,
            o.x,
            o.speed,
            frame,
            o.limits,
            o.course,
            n_frames=self.n_frames,
            crashed=o.crashed,
            course_cos=o.cc,
            speed_floor=self.speed_floor,
            kernels=self._kernels,
        )
        return self.envelope, breach


@dataclass
class EnvelopeAudit:
    """What ``audit_envelopes`` saw: frames and car-frames checked; car-frames outside their
    envelope (``outside``; ``outside_crashed`` of them by cars that had crashed); refresh breaches
    of cars that had not; premise violations (``heading``, ``course``: frames where a car's heading
    or course cosine broke its bound); the largest |acceleration| and the speeds (m/s) of cars that
    had not crashed; the largest course (rad) on fast and slow frames; ``overshoot``, the farthest
    (m) a car's centre went outside the centres of the lanes it had as lane or target lane in the
    last ``2 n_frames`` frames (measured: the lateral envelope is not proven); the median envelope
    width (m) at each policy instant's last frame; the seconds spent computing envelopes;
    ``decidable`` of ``car_instants``: cars (not crashed) that MOBIL may move to another lane within
    ``n_frames`` (a change under way, or its ``timer`` passing ``LANE_CHANGE_DELAY``), and
    ``lane_changes``: the target lanes that changed (decisions and aborts)."""

    frames: int = 0
    car_frames: int = 0
    outside: int = 0
    outside_crashed: int = 0
    refresh_breaches: int = 0
    heading: int = 0
    course: int = 0
    acc_max: float = 0.0
    speed_range: tuple[float, float] = (math.inf, -math.inf)
    course_fast: float = 0.0
    course_slow: float = 0.0
    widths: list = field(default_factory=list)
    overshoot: float = 0.0
    decidable: int = 0
    car_instants: int = 0
    lane_changes: int = 0
    envelope_s: float = 0.0
    instants: int = 0


def audit_envelopes(env, steps: int, n_frames: int, action=1, audit: EnvelopeAudit | None = None) -> EnvelopeAudit:
    """Drive a reset highway-env ``env`` (straight road, IDM traffic) ``steps`` policy steps with
    ``action`` and check every other car on every simulation frame against its envelope over
    ``n_frames`` frames, refreshed at every policy instant, and the premises (module docstring) as
    each frame is stepped. The measurement behind ``tests/test_idm_envelope.py``."""
    audit = EnvelopeAudit() if audit is None else audit
    road, ego = env.unwrapped.road, env.unwrapped.vehicle
    others = [v for v in road.vehicles if v is not ego]
    dt = 1.0 / env.unwrapped.config["simulation_frequency"]
    traffic = IDMTraffic(n_frames)
    frames: list[tuple] = []
    recent: list[list[tuple[int, float]]] = [[] for _ in others]  # lane centres (y) targeted lately
    road_step = road.step

    def recorded(d):  # each car as its frame is stepped (actions chosen), then its state after
        f0 = int(env.unwrapped.steps)  # highway-env counts the frame after stepping the road
        before = (
            f0,
            np.array([v.heading for v in others]),
            np.array([math.atan(0.5 * math.tan(float(v.action["steering"]))) for v in others]),
            np.array([float(v.action["acceleration"]) for v in others]),
        )
        road_step(d)
        after = (f0 + 1, np.array([v.position[0] for v in others]), np.array([v.speed for v in others]))
        out = []
        for i, v in enumerate(others):
            recent[i] = [c for c in recent[i] if c[0] > f0 + 1 - 2 * n_frames]
            recent[i] += [
                (f0 + 1, float(road.network.get_lane(k).position(0.0, 0.0)[1]))
                for k in (v.lane_index, v.target_lane_index)
            ]
            if not v.crashed:
                ys, y = [c[1] for c in recent[i]], float(v.position[1])
                out.append(max(0.0, y - max(ys), min(ys) - y))
        frames.append((*before, *after, np.array([v.crashed for v in others]), max(out, default=0.0)))

    road.step = recorded
    crashed_ever = np.array([v.crashed for v in others], dtype=bool)
    envelope = None
    try:
        for _ in range(steps):
            t0 = time.perf_counter()
            if envelope is None:
                envelope = traffic.reset(env)
            else:
                envelope, breach = traffic.refresh(env)
                audit.refresh_breaches += int((breach & ~crashed_ever).sum())
            audit.envelope_s += time.perf_counter() - t0
            assert traffic.last is not None
            course, heading_bound = traffic.last.course, traffic.last.heading_bound
            audit.instants += 1
            targets = [v.target_lane_index for v in others]
            for v in others:
                if not v.crashed:
                    audit.car_instants += 1
                    audit.decidable += bool(v.enable_lane_change) and (
                        v.lane_index != v.target_lane_index
                        or float(v.timer) + (n_frames - 1) * dt > float(v.LANE_CHANGE_DELAY)
                    )
            frames.clear()
            _, _, term, trunc, _ = env.step(action)
            for f0, heading, beta, acc, f, x, speed, crashed, overshoot in frames:
                audit.overshoot = max(audit.overshoot, overshoot)
                live = ~crashed_ever
                audit.heading += int((np.abs(heading[live]) > heading_bound[live]).sum())
                v_lo = envelope.v_lo[:, envelope.column(f0)]
                c = np.abs(heading + beta)
                audit.course += int((np.cos(heading + beta)[live] < course.lower(v_lo)[live]).sum())
                fast = live & (v_lo >= course.fast_speed)
                audit.course_fast = max(audit.course_fast, float(np.max(c[fast], initial=0.0)))
                audit.course_slow = max(audit.course_slow, float(np.max(c[live & ~fast], initial=0.0)))
                audit.acc_max = max(audit.acc_max, float(np.max(np.abs(acc[live]), initial=0.0)))
                crashed_ever |= crashed
                live = ~crashed_ever
                if live.any():
                    lo, hi = audit.speed_range
                    audit.speed_range = (min(lo, float(speed[live].min())), max(hi, float(speed[live].max())))
                bad = ~envelope.contains(x, speed, f)
                audit.frames += 1
                audit.car_frames += len(others)
                audit.outside += int(bad.sum())
                audit.outside_crashed += int((bad & crashed_ever).sum())
            audit.lane_changes += sum(t != v.target_lane_index for t, v in zip(targets, others, strict=True))
            audit.widths.append(float(np.median(envelope.x_hi[:, -1] - envelope.x_lo[:, -1])))
            if term or trunc:
                break
    finally:
        road.step = road_step
    return audit
