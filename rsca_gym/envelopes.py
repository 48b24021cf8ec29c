"""Longitudinal envelopes of other vehicles, frame by frame: where a car driven by rules we do not
control can be, given only bounds every simulation frame obeys (issue 26, step 4).

The frame model is highway-env's explicit Euler step of a kinematic car, one frame of ``dt`` s:

    x_{j+1} = x_j + v_j c_j dt,        v_{j+1} = v_j + a_j dt,

with x the position along the road (m), v the signed speed (m/s), ``c_j = cos(course_j)`` the
cosine of the velocity's angle to the road and ``a_j`` the frame's acceleration. What is known
(``FrameLimits``, ``CourseBound``):

- ``|a_j| <= acc_max`` while ``speed_min <= v_j <= speed_max``; outside that range the
  acceleration is clipped towards it (highway-env's ``Vehicle.clip_actions``): above
  ``speed_max`` it is at most ``speed_max - v_j``, below ``speed_min`` at least ``speed_min - v_j``;
- ``c_lo_j <= c_j <= 1`` with ``c_lo_j = cos_fast`` on frames where the speed is known to be at
  least ``fast_speed``, ``cos_slow`` otherwise (``cos_slow <= cos_fast``);
- a car already *crashed* brakes with ``a_j = -v_j`` (highway-env's crashed cars) and keeps its
  course, so ``v_{j+1} = v_j (1 - dt)`` and ``c_j = cos(course)`` exactly.

**The envelope** (``predict_envelope``) is the interval recurrence from the observed (x_0, v_0):
``[v_lo, v_hi]_{j+1}`` is the image of ``[v_lo, v_hi]_j`` under every allowed acceleration (the
clip makes the map jump at ``speed_max`` and ``speed_min``, so the image is taken on both pieces),
and ``[x_lo, x_hi]_{j+1} = [x_lo, x_hi]_j + dt [min, max] {v c : v in [v_lo, v_hi]_j, c in
[c_lo_j, 1]}`` (a product of intervals: its extremes are at the four corners). By induction every
frame sequence the limits allow stays inside, at every frame. Nothing about the car's intentions
is assumed: an IDM car braking for a car the shield cannot see, a MOBIL lane change, a car
reversing after a stop are all inside.

**Refreshing is sound** (``refresh_envelope``). Both recurrences are inclusion-monotone: a
sub-interval maps into the image of the interval (the speed map is monotone on each piece and the
image is taken over the whole interval; ``v c`` over a smaller box has a smaller range; ``c_lo``
only grows with ``v_lo``, since ``cos_slow <= cos_fast``). An observation at frame k inside the
envelope is a degenerate sub-interval of frame k's box, so the envelope predicted from it is,
frame by frame, inside the previous one. In floating point this could fail by ulps, so the refresh
intersects the two, which makes the subset exact: a plan that avoided the old envelope avoids the
new one. An observation outside the previous envelope (beyond its margins) is a *breach*: the car
did something the limits exclude (a collision between other cars moves them by an impact); the
refresh then restarts that car from its observation and reports it.

**Rounding.** highway-env adds ``v dt cos`` to positions of up to 10^4 m, each frame rounding by
about 1e-12 m; the envelope is widened by ``margin_x`` (m) and ``margin_v`` (m/s) per frame.
Numpy only: the highway-env facts that give the limits are in ``adapters/highway/idm_envelope.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .fast import Kernels

__all__ = ["CourseBound", "Envelope", "FrameLimits", "predict_envelope", "refresh_envelope"]

MARGIN_X = 1e-7  # m per frame, far above the rounding of positions of 1e4 m (~2e-12 a frame)
MARGIN_V = 1e-12  # m/s per frame (speeds of 40 m/s round by ~7e-15 a frame)


@dataclass(frozen=True)
class FrameLimits:
    """What every frame obeys: ``dt`` (s), ``|a| <= acc_max`` (m/s²) inside ``[speed_min, speed_max]``
    (m/s), the acceleration clipped towards that range outside it."""

    dt: float
    acc_max: float
    speed_min: float
    speed_max: float

    def __post_init__(self) -> None:
        for name in ("dt", "acc_max", "speed_min", "speed_max"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"FrameLimits.{name} must be finite, got {getattr(self, name)!r}")
        if not 0.0 < self.dt < 1.0:
            raise ValueError(
                f"FrameLimits.dt must be in (0, 1) s (the crash decay v (1 - dt) assumes it), got {self.dt}"
            )
        if self.acc_max < 0 or self.speed_min > self.speed_max:
            raise ValueError(
                f"FrameLimits needs acc_max >= 0 and speed_min <= speed_max, got {self.acc_max}, "
                f"[{self.speed_min}, {self.speed_max}]"
            )


@dataclass(frozen=True)
class CourseBound:
    """Lower bounds of ``cos(course)`` per vehicle ``(M,)``: ``cos_fast`` on frames whose speed is
    known to be ``>= fast_speed`` (m/s), ``cos_slow`` on the others (``-1 <= cos_slow <= cos_fast <= 1``)."""

    fast_speed: np.ndarray
    cos_fast: np.ndarray
    cos_slow: np.ndarray

    def __post_init__(self) -> None:
        arrays = [
            np.atleast_1d(np.asarray(getattr(self, n), dtype=float)) for n in ("fast_speed", "cos_fast", "cos_slow")
        ]
        shape = np.broadcast_shapes(*(a.shape for a in arrays))
        for name, a in zip(("fast_speed", "cos_fast", "cos_slow"), arrays, strict=True):
            object.__setattr__(self, name, np.broadcast_to(a, shape))
        if np.any(np.isnan(self.fast_speed)) or not (
            np.all(-1.0 <= self.cos_slow) and np.all(self.cos_slow <= self.cos_fast) and np.all(self.cos_fast <= 1.0)
        ):
            raise ValueError("CourseBound needs -1 <= cos_slow <= cos_fast <= 1 and fast_speed not NaN")

    def lower(self, v_lo: np.ndarray) -> np.ndarray:
        """``(M,)``: the bound on a frame whose speed is known to be ``>= v_lo`` (non-decreasing in it)."""
        return np.where(v_lo >= self.fast_speed, self.cos_fast, self.cos_slow)


@dataclass(frozen=True)
class Envelope:
    """Bounds ``(M, F + 1)`` at frames ``frame0 .. frame0 + F`` (absolute frame numbers): position
    ``[x_lo, x_hi]`` (m) and speed ``[v_lo, v_hi]`` (m/s) of each vehicle."""

    x_lo: np.ndarray
    x_hi: np.ndarray
    v_lo: np.ndarray
    v_hi: np.ndarray
    frame0: int

    @property
    def n_frames(self) -> int:
        return self.x_lo.shape[1] - 1

    def column(self, frame: int) -> int:
        """The column of absolute ``frame``; ``IndexError`` outside the envelope's frames."""
        j = frame - self.frame0
        if not 0 <= j <= self.n_frames:
            raise IndexError(
                f"frame {frame} is outside this envelope's frames {self.frame0}..{self.frame0 + self.n_frames}"
            )
        return j

    def contains(self, x: np.ndarray, v: np.ndarray, frame: int) -> np.ndarray:
        """``(M,)``: is each vehicle's observed (x, v) inside its bounds at absolute ``frame`` (NaN: no)."""
        j = self.column(frame)
        x, v = np.asarray(x, dtype=float), np.asarray(v, dtype=float)
        return (self.x_lo[:, j] <= x) & (x <= self.x_hi[:, j]) & (self.v_lo[:, j] <= v) & (v <= self.v_hi[:, j])


def _speed_image(lo: np.ndarray, hi: np.ndarray, lim: FrameLimits) -> tuple[np.ndarray, np.ndarray]:
    """The speeds one frame later from any speed in ``[lo, hi]`` under ``lim`` (the clip's two pieces)."""
    dt, a, vmin, vmax = lim.dt, lim.acc_max, lim.speed_min, lim.speed_max
    if lo.min() >= vmin and hi.max() <= vmax:  # inside the range: both pieces give v -/+ a dt (to the bit)
        return lo - a * dt, hi + a * dt

    def up(v):  # the largest next speed from v
        return np.where(v > vmax, v + (vmax - v) * dt, np.where(v < vmin, v + np.maximum(a, vmin - v) * dt, v + a * dt))

    def down(v):  # the least next speed from v
        return np.where(
            v < vmin, v + (vmin - v) * dt, np.where(v > vmax, v + np.minimum(-a, vmax - v) * dt, v - a * dt)
        )

    # each map is increasing on each piece and jumps at the range's ends: the extremes over [lo, hi]
    # are at hi, lo, or at the ends of the range inside [lo, hi]
    hi_next = np.maximum(up(hi), np.where(lo <= vmax, up(np.minimum(hi, vmax)), -np.inf))
    lo_next = np.minimum(down(lo), np.where(hi >= vmin, down(np.maximum(lo, vmin)), np.inf))
    return lo_next, hi_next


def predict_envelope(
    x: np.ndarray,
    v: np.ndarray,
    n_frames: int,
    limits: FrameLimits,
    course: CourseBound,
    *,
    crashed: np.ndarray | None = None,
    course_cos: np.ndarray | None = None,
    frame0: int = 0,
    margin_x: float = MARGIN_X,
    margin_v: float = MARGIN_V,
    speed_floor: float = -math.inf,
    kernels: Kernels | None = None,
) -> Envelope:
    """The envelope of vehicles observed at ``x (M,)`` m, ``v (M,)`` m/s at absolute frame ``frame0``,
    over ``n_frames`` frames (module docstring). ``crashed (M,)``: cars already crashed, which brake
    with ``a = -v`` on the fixed course whose cosine is ``course_cos (M,)``. ``speed_floor`` (m/s):
    a rule the cars are assumed to keep beyond the limits (0: they do not reverse); the lower speed
    bound never goes below it, so a car seen slower is outside the envelope (a breach). A car
    observed below it has broken the rule already: its envelope is the limits' alone.
    ``kernels`` (``fast.kernels()``): the recurrence compiled, bit-identical (``_kernels.envelope_frames``)."""
    x = np.atleast_1d(np.asarray(x, dtype=float))
    v = np.atleast_1d(np.asarray(v, dtype=float))
    M = x.shape[0]
    if v.shape != (M,) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
        raise ValueError(f"x and v must be finite arrays of one shape, got {x.shape} and {v.shape}")
    if n_frames < 0:
        raise ValueError(f"n_frames must be >= 0, got {n_frames}")
    crashed = np.zeros(M, dtype=bool) if crashed is None else np.asarray(crashed, dtype=bool)
    any_crashed = bool(crashed.any())
    if any_crashed:
        if course_cos is None or np.shape(course_cos) != (M,):
            raise ValueError("crashed vehicles need course_cos (M,): the cosine of their fixed course")
        cc = np.asarray(course_cos, dtype=float)
    F = n_frames
    floor = np.where(v >= speed_floor, speed_floor, -np.inf)  # (M,): the rule, where it still holds
    if kernels is not None:
        shape = (M,)
        x_lo, x_hi, v_lo, v_hi = kernels.envelope_frames(
            x, v, int(F), float(limits.dt), float(limits.acc_max), float(limits.speed_min), float(limits.speed_max),
            np.ascontiguousarray(np.broadcast_to(course.fast_speed, shape), dtype=float),
            np.ascontiguousarray(np.broadcast_to(course.cos_fast, shape), dtype=float),
            np.ascontiguousarray(np.broadcast_to(course.cos_slow, shape), dtype=float),
            crashed, cc if any_crashed else np.zeros(M), float(margin_x), float(margin_v), floor,
        )  # fmt: skip
        return Envelope(x_lo, x_hi, v_lo, v_hi, frame0)
    x_lo, x_hi = np.empty((M, F + 1)), np.empty((M, F + 1))
    v_lo, v_hi = np.empty((M, F + 1)), np.empty((M, F + 1))
    x_lo[:, 0], x_hi[:, 0] = x - margin_x, x + margin_x
    v_lo[:, 0], v_hi[:, 0] = v - margin_v, v + margin_v
    dt = limits.dt
    for j in range(F):
        lo, hi = v_lo[:, j], v_hi[:, j]
        c_lo = course.lower(lo)
        c_hi = np.ones(M)
        if any_crashed:
            c_lo, c_hi = np.where(crashed, cc, c_lo), np.where(crashed, cc, c_hi)
        p1, p2, p3, p4 = lo * c_lo, lo * c_hi, hi * c_lo, hi * c_hi  # v c at the box's corners
        x_lo[:, j + 1] = x_lo[:, j] + np.minimum(np.minimum(p1, p2), np.minimum(p3, p4)) * dt - margin_x
        x_hi[:, j + 1] = x_hi[:, j] + np.maximum(np.maximum(p1, p2), np.maximum(p3, p4)) * dt + margin_x
        n_lo, n_hi = _speed_image(lo, hi, limits)
        if any_crashed:  # v (1 - dt) is increasing in v
            n_lo, n_hi = np.where(crashed, lo * (1.0 - dt), n_lo), np.where(crashed, hi * (1.0 - dt), n_hi)
        v_lo[:, j + 1], v_hi[:, j + 1] = np.maximum(n_lo, floor) - margin_v, n_hi + margin_v
    return Envelope(x_lo, x_hi, v_lo, v_hi, frame0)


def refresh_envelope(
    previous: Envelope,
    x: np.ndarray,
    v: np.ndarray,
    frame: int,
    limits: FrameLimits,
    course: CourseBound,
    *,
    n_frames: int | None = None,
    crashed: np.ndarray | None = None,
    course_cos: np.ndarray | None = None,
    speed_floor: float = -math.inf,
    kernels: Kernels | None = None,
) -> tuple[Envelope, np.ndarray]:
    """The envelope predicted again from the observation at absolute ``frame`` (inside ``previous``'s
    frames), over ``n_frames`` (default: to ``previous``'s last frame). Returns ``(envelope,
    breach)``: ``breach (M,)`` marks vehicles observed outside ``previous``; elsewhere the result is
    the fresh envelope intersected with ``previous`` on their common frames (a subset of it: module
    docstring), and a breaching vehicle restarts from its observation. ``speed_floor``: as in
    ``predict_envelope`` (the same floor as ``previous``'s)."""
    k = previous.column(frame)
    F = previous.n_frames - k if n_frames is None else n_frames
    fresh = predict_envelope(
        x, v, F, limits, course, crashed=crashed, course_cos=course_cos, frame0=frame, speed_floor=speed_floor,
        kernels=kernels,
    )  # fmt: skip
    breach = ~previous.contains(x, v, frame)
    common = min(F, previous.n_frames - k) + 1
    keep = ~breach[:, None]
    out: dict[str, np.ndarray] = {}
    for name, pick in (("x_lo", np.maximum), ("x_hi", np.minimum), ("v_lo", np.maximum), ("v_hi", np.minimum)):
        new, old = getattr(fresh, name).copy(), getattr(previous, name)[:, k : k + common]
        new[:, :common] = np.where(keep, pick(new[:, :common], old), new[:, :common])
        out[name] = new
    return Envelope(**out, frame0=frame), breach
