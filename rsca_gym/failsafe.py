"""Fail-safe braking behind vehicles known only as envelopes: which accelerations keep the ego able
to stop before any of them, on every simulation frame (issue 26, step 5, longitudinal part).

**Frames.** The ego moves by highway-env's explicit Euler frames of ``dt`` s, holding one
acceleration ``a_k`` for the ``frames`` frames of a policy step: ``x += v cos(course) dt``, then
``v += a dt`` (with ``a`` pulled towards ``[speed_min, speed_max]`` outside that range, as
``Vehicle.clip_actions`` does). ``ego_frames`` replays the speeds with the same float operations,
so they are the env's to the bit, and bounds the position from above by ``x += |v| dt``: the env's
increment ``(v cos) dt`` is at most ``|v| dt`` in floats too (``|cos| <= 1`` and rounding is
monotone), and float sums are monotone in their terms, so ``x_hi`` is an exact upper bound, with
no margin.

**The fail-safe manoeuvre** from a policy instant of speed v applies ``brake(v)`` (the
acceleration the env will apply, e.g. ``StoppingBrake``: ``max(-b, -v / (frames dt))``, which
ends at standstill instead of reversing, through the env's action map) at every policy instant until the speed is at most
``STANDSTILL``. A car at standstill is not at fault in a collision (the legal-safety notion of
Pek & Althoff); ``tests`` and the at-fault accounting use the same threshold.

**Clear** (``clear``): a step of acceleration ``a`` followed by the fail-safe manoeuvre is clear
of vehicles with envelopes ``x_lo, v_lo, v_hi`` (``rsca_gym.envelopes``) when on every frame j at
which the ego moves (``|v|`` above ``STANDSTILL`` at frame j - 1 or j)

    x_lo_j - x_hi_j > clearance + max(|v_ego_j|, |v_other_j|_max) dt + CLEAR_MARGIN

and the ego never reverses (``v_j >= -STANDSTILL``). For highway-env this is its own test's
early exit (``RoadObject._is_colliding``: no collision and no impact between two cars whose
centres are further apart than their half diagonals plus the first car's speed times dt), with
``clearance`` the sum of the two half diagonals: the centres' distance is at least their distance
along x. Lateral positions and headings do not enter; which vehicles must be cleared (those ahead
in the ego's lane) is the caller's choice.

**The guarantee** (recursive feasibility). Suppose the step chosen at instant k was clear against
envelope E_k, and the env then did what the frames replay (its speeds equal the replay's; its
position is at most the bound). At k + 1 the fail-safe manoeuvre alone is clear against E_{k+1}:
its accelerations are ``brake`` of the same speeds, so its speeds are the tail of those checked at
k; its position bounds start from an observed position at most the bound of k and add the same
increments, so they are at most those of k; and E_{k+1} is inside E_k on their common frames
(``refresh_envelope``'s subset property), which cover the manoeuvre's frames if E_k's did (they
end at the same absolute frame). So a clear step exists at every instant while the envelopes hold
(``largest_clear`` falls back to the manoeuvre's own step); what can break it is a vehicle that
leaves its envelope (a breach) or one that was not among those cleared at k (a cut-in), both
reported by the caller.

**A car behind, after a lane change** (``duty_frames``, ``follower_gap``). When the ego enters a
lane in front of a car (its *follower* there), that car cannot be cleared by the ego's braking: it
is cleared by its own. The ego's entry is *safe* when the follower, had it accelerated at most
``a_up`` for ``reaction`` frames and then braked at ``b_f`` to standstill (its *duty*), stays
behind the ego's fail-safe manoeuvre on every frame with the same early-exit distance as above,
the ego's position now bounded from below. A follower that then drives into the ego did not brake
as its duty asked: it is at fault (Pek & Althoff's safe distance, with the follower's reaction).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .envelopes import Envelope
from .fast import Kernels

__all__ = [
    "CLEAR_MARGIN",
    "STANDSTILL",
    "Clearance",
    "EgoFrames",
    "StoppingBrake",
    "bicycle_frames",
    "clear",
    "duty_frames",
    "ego_frames",
    "entry_for",
    "failsafe_accelerations",
    "follower_gap",
    "largest_clear",
    "lmap_entry",
    "stopping_brake",
    "straight_stop_band",
]

STANDSTILL = 1e-6  # m/s: a car this slow is at standstill (it moves less than 1 µm a second)
CLEAR_MARGIN = 1e-9  # m: above the rounding of highway-env's centre distance (~1e-12 m at 1e4 m)


@dataclass(frozen=True)
class EgoFrames:
    """The ego's frames: ``dt`` (s), ``frames`` per policy step, its speed clip ``[speed_min,
    speed_max]`` (m/s; highway-env's ``Vehicle.MIN_SPEED`` / ``MAX_SPEED``)."""

    dt: float
    frames: int
    speed_min: float = -40.0
    speed_max: float = 40.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"EgoFrames.dt must be a finite number > 0 (s), got {self.dt!r}")
        if not (isinstance(self.frames, int) and self.frames >= 1):
            raise ValueError(f"EgoFrames.frames must be an integer >= 1, got {self.frames!r}")
        if not self.speed_min < 0.0 < self.speed_max:
            raise ValueError(f"EgoFrames needs speed_min < 0 < speed_max, got [{self.speed_min}, {self.speed_max}]")


def lmap_entry(entry: float, lo: float, hi: float) -> float:
    """The value highway-env applies for an action entry: clipped to [-1, 1] and mapped onto
    ``[lo, hi]`` by ``utils.lmap``, the same float operations in the same order."""
    entry = min(max(float(entry), -1.0), 1.0)
    return lo + (entry - (-1)) * (hi - lo) / (1 - (-1))


def entry_for(value: float, lo: float, hi: float) -> float:
    """The action entry in [-1, 1] whose ``lmap_entry`` is ``value``, up to the map's rounding."""
    return min(max((value - lo) * 2.0 / (hi - lo) - 1.0, -1.0), 1.0)


def _clipped(a: float, v: float, ego: EgoFrames) -> float:
    """``Vehicle.clip_actions``' acceleration at speed ``v``, the same operations (it rewrites the
    held action, so the caller keeps the result for the step's later frames)."""
    if v > ego.speed_max:
        return min(a, 1.0 * (ego.speed_max - v))
    if v < ego.speed_min:
        return max(a, 1.0 * (ego.speed_min - v))
    return a


@dataclass(frozen=True)
class StoppingBrake:
    """The fail-safe acceleration at a policy instant of speed v: ``max(-b, -v / T)`` (m/s², T the
    policy period in s): full braking at ``b`` until the last step, which ends at standstill
    (within rounding). With ``action_range`` ``(lo, hi)`` (m/s²) it is the acceleration the env
    applies for the action entry sent for it (``entry``; highway-env's ``utils.lmap``)."""

    b: float
    T: float
    action_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.b) and self.b > 0):
            raise ValueError(f"the braking deceleration b must be a finite number > 0 (m/s²), got {self.b!r}")
        if self.action_range is not None and not self.action_range[0] <= -self.b < 0 < self.action_range[1]:
            raise ValueError(f"brake {self.b} m/s² is outside the action's acceleration range {self.action_range}")

    def entry(self, v: float) -> float:
        """The action entry in [-1, 1] for speed ``v`` (m/s), clipped (needs ``action_range``)."""
        assert self.action_range is not None
        return entry_for(max(-self.b, -v / self.T), *self.action_range)

    def applied(self, entry: float) -> float:
        """The acceleration (m/s²) the env applies for an action entry (``lmap_entry``)."""
        assert self.action_range is not None
        return lmap_entry(entry, *self.action_range)

    def __call__(self, v: float) -> float:
        if self.action_range is None:
            return max(-self.b, -v / self.T)
        return self.applied(self.entry(v))


def stopping_brake(b: float, ego: EgoFrames, action_range: tuple[float, float] | None = None) -> StoppingBrake:
    """``StoppingBrake`` for the ego's policy period (``frames dt``)."""
    return StoppingBrake(float(b), ego.frames * ego.dt, action_range)


def _frames(x: float, v: float, a: float, ego: EgoFrames, xs: list[float], vs: list[float]) -> tuple[float, float]:
    """One policy step of held ``a`` from (x, v): appends each frame's position bound and speed."""
    dt = ego.dt
    for _ in range(ego.frames):
        a = _clipped(a, v, ego)  # and stays clipped for the step's later frames
        x = x + abs(v) * dt
        v = v + a * dt
        xs.append(x)
        vs.append(v)
    return x, v


def ego_frames(x: float, v: float, accelerations, ego: EgoFrames) -> tuple[np.ndarray, np.ndarray]:
    """``(x_hi, v)``, each ``(n frames + 1,)``: the position bound (m) and the speed (m/s) at every
    frame of policy steps holding ``accelerations`` (m/s², one per step), from (x, v)."""
    xs, vs = [float(x)], [float(v)]
    xf, vf = xs[0], vs[0]
    for a in accelerations:
        xf, vf = _frames(xf, vf, float(a), ego, xs, vs)
    return np.array(xs), np.array(vs)


def failsafe_accelerations(
    x: float,
    v: float,
    first: float,
    brake: Callable[[float], float],
    ego: EgoFrames,
    max_frames: int,
    kernels: Kernels | None = None,
) -> tuple[np.ndarray, np.ndarray, list[float], bool]:
    """A step of ``first`` (m/s²) and then the fail-safe manoeuvre, replayed until a policy instant
    at standstill or ``max_frames`` frames. Returns ``(x_hi, v, accelerations, stopped)``.
    ``kernels`` (``fast.kernels()``): a ``StoppingBrake`` is replayed compiled, bit-identically."""
    if kernels is not None and isinstance(brake, StoppingBrake):
        lo, hi = brake.action_range or (0.0, 0.0)
        xs_k, vs_k, accs_k, stopped_k = kernels.failsafe_frames(
            float(x), float(v), float(first), brake.b, brake.T, float(lo), float(hi),
            brake.action_range is not None, ego.frames, ego.dt, ego.speed_min, ego.speed_max,
            int(max_frames), STANDSTILL,
        )  # fmt: skip
        return xs_k, vs_k, [float(a) for a in accs_k], bool(stopped_k)
    xs, vs = [float(x)], [float(v)]
    xf, vf = _frames(xs[0], vs[0], float(first), ego, xs, vs)
    accs = [float(first)]
    while abs(vf) > STANDSTILL and len(xs) - 1 + ego.frames <= max_frames:
        a = float(brake(vf))
        accs.append(a)
        xf, vf = _frames(xf, vf, a, ego, xs, vs)
    return np.array(xs), np.array(vs), accs, abs(vf) <= STANDSTILL


def bicycle_frames(
    x: float, y: float, heading: float, v: float, a: float, delta: float, ego: EgoFrames, length: float
) -> np.ndarray:
    """``(frames + 1, 4)``: ``[x, y, heading, speed]`` at every frame of one policy step holding the
    acceleration ``a`` (m/s²) and the steering angle ``delta`` (rad): highway-env's
    ``Vehicle.step`` (kinematic bicycle, slip ``beta = arctan(tan(delta) / 2)``, explicit Euler,
    position first) with the same numpy operations, so the frames are the env's to the bit (tested
    against it; the speed clip as in ``ego_frames``)."""
    dt = ego.dt
    beta = np.arctan(1 / 2 * np.tan(delta))
    pos = np.array([x, y], dtype=float)
    h, spd, acc = heading, v, a
    out = np.empty((ego.frames + 1, 4))
    out[0] = (x, y, h, spd)
    for j in range(ego.frames):
        acc = _clipped(acc, spd, ego)
        vel = spd * np.array([np.cos(h + beta), np.sin(h + beta)])
        pos += vel * dt
        h += spd * np.sin(beta) / (length / 2) * dt
        spd += acc * dt
        out[j + 1] = (pos[0], pos[1], h, spd)
    return out


def straight_stop_band(y: float, heading: float, progress: float) -> tuple[float, float]:
    """The lateral positions (m) a car at ``y`` covers while it stops steering straight (slip 0: its
    heading stays exactly, ``y += v sin(heading) dt`` per frame) over at most ``progress`` m of
    ``|v| dt`` (``Clearance.stop_progress``): ``|sin(heading)| progress`` on the heading's side,
    widened by 1e-12 of itself and ``CLEAR_MARGIN`` for the frames' rounding."""
    drift = abs(math.sin(heading)) * progress * (1.0 + 1e-12) + CLEAR_MARGIN
    if math.sin(heading) >= 0:
        return y - CLEAR_MARGIN, y + drift
    return y - drift, y + CLEAR_MARGIN


@dataclass(frozen=True)
class Clearance:
    """What ``clear`` found: ``ok``; ``reason`` (``""``, ``"reverses"``, ``"horizon"``: the ego does
    not stop within the envelopes' frames, or ``"gap"``); the least margin over the checked frames
    and vehicles (m; ``inf`` with none); the first frame (relative) and vehicle where the gap failed
    (-1: none); the frames replayed and the accelerations per step; ``stop_progress``: the bound on
    the distance (m) the manoeuvre covers after the first step (``x_hi``'s increase, and ``|v| T``
    for the last step to exact standstill)."""

    ok: bool
    reason: str
    least_gap: float
    frame: int
    vehicle: int
    n_frames: int
    accelerations: tuple[float, ...]
    stop_progress: float = math.inf


def clear(
    x: float,
    v: float,
    first: float,
    brake: Callable[[float], float],
    ego: EgoFrames,
    others: Envelope,
    clearance: np.ndarray | float,
    frame: int,
    kernels: Kernels | None = None,
) -> Clearance:
    """Is a step of acceleration ``first`` (m/s²) from the ego's (x, v) at absolute ``frame``,
    followed by the fail-safe manoeuvre ``brake``, clear of ``others`` (module docstring)?
    ``clearance`` (m, scalar or ``(M,)``): the centre distance each vehicle needs beyond the speed
    term. ``others`` must start at or before ``frame`` and cover the manoeuvre's frames."""
    j0 = others.column(frame)
    room = others.n_frames - j0
    xs, vs, accs, stopped = failsafe_accelerations(x, v, first, brake, ego, room, kernels)
    n = xs.shape[0] - 1
    # to the last frame replayed, plus the step that takes a speed at most STANDSTILL to 0 (a
    # car that slow still moves, and a lateral bound must count every micrometre)
    progress = float(xs[-1] - xs[min(ego.frames, n)]) + abs(float(vs[-1])) * ego.frames * ego.dt
    if np.any(vs < -STANDSTILL):
        return Clearance(False, "reverses", -math.inf, int(np.argmax(vs < -STANDSTILL)), -1, n, tuple(accs), progress)
    moving = np.maximum(np.abs(vs[:-1]), np.abs(vs[1:])) > STANDSTILL  # frames 1..n
    M = others.x_lo.shape[0]
    if M == 0 or not moving.any():
        ok = stopped or not moving.any()
        return Clearance(ok, "" if ok else "horizon", math.inf, -1, -1, n, tuple(accs), progress)
    cols = slice(j0 + 1, j0 + n + 1)
    x_lo = others.x_lo[:, cols]
    s_abs = np.maximum(np.abs(others.v_lo[:, cols]), np.abs(others.v_hi[:, cols]))
    need = np.asarray(clearance, dtype=float).reshape(-1, 1) + np.maximum(np.abs(vs[1:]), s_abs) * ego.dt
    gap = np.where(moving, x_lo - xs[1:] - need, np.inf)  # (M, n)
    least = float(gap.min())
    if not least > CLEAR_MARGIN:
        i, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
        return Clearance(False, "gap", least, int(j) + 1, int(i), n, tuple(accs), progress)
    if not stopped:
        return Clearance(False, "horizon", least, -1, -1, n, tuple(accs), progress)
    return Clearance(True, "", least, -1, -1, n, tuple(accs), progress)


def largest_clear(
    want: float,
    backup: float,
    applied: Callable[[float], float],
    check: Callable[[float], Clearance],
    iterations: int = 30,
) -> tuple[float, Clearance]:
    """The action entry to send: ``want`` if its step is clear, else the largest entry between the
    ``backup`` (the fail-safe manoeuvre's own entry) and ``want`` found clear by bisection, else the
    backup (whose ``Clearance`` then says why even it is not clear: a breach or a cut-in).
    ``applied`` maps an entry to the acceleration the env applies; ``check`` an acceleration to
    its ``Clearance``. Every returned clear entry was checked itself, not inferred."""
    c = check(applied(want))
    if c.ok:
        return want, c
    cb = check(applied(backup))
    if not cb.ok or want <= backup:
        return backup, cb
    lo, hi, c_lo = backup, want, cb
    for _ in range(iterations):  # invariant: lo clear, hi not
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        cm = check(applied(mid))
        if cm.ok:
            lo, c_lo = mid, cm
        else:
            hi = mid
    return lo, c_lo


def duty_frames(
    x: float, v: float, n: int, dt: float, b_f: float, reaction: int = 0, a_up: float = 0.0, v_max: float = 40.0
) -> tuple[np.ndarray, np.ndarray]:
    """``(x_hi, v)``, each ``(n + 1,)``: a follower's duty from (x, v) (m, m/s): ``reaction``
    frames of acceleration ``a_up`` (m/s², up to ``v_max``), then braking at ``b_f`` (m/s²) to
    standstill, by explicit Euler frames of ``dt`` s, the position bounded from above by
    ``x += |v| dt`` as in ``ego_frames``."""
    xs, vs = np.empty(n + 1), np.empty(n + 1)
    xs[0], vs[0] = x, v
    for j in range(n):
        x = x + abs(v) * dt
        v = min(v + a_up * dt, max(v, v_max)) if j < reaction else max(v - b_f * dt, min(v, 0.0))
        xs[j + 1], vs[j + 1] = x, v
    return xs, vs


def follower_gap(
    ego_x_lo: np.ndarray,
    ego_v: np.ndarray,
    creep: float,
    follower_x: float,
    follower_v: float,
    clearance: float,
    dt: float,
    b_f: float,
    reaction: int = 0,
    a_up: float = 0.0,
) -> float:
    """The least of ``ego_x_lo_j - x_hi_j - clearance - max(|v_ego_j|, |v_j|) dt`` (m) over the
    frames j >= 1 at which either car moves, the follower on its duty (``duty_frames``) until it
    stands still and the ego beyond its last frame at ``ego_x_lo[-1] - creep`` (standing; ``creep``
    bounds the distance it may still roll back, m); ``inf`` when neither moves. The entry is safe
    when this exceeds ``CLEAR_MARGIN``."""
    if not b_f > 0:
        raise ValueError(f"the follower's braking b_f must be > 0 (m/s²), got {b_f!r}")
    ego_x_lo, ego_v = np.asarray(ego_x_lo, dtype=float), np.asarray(ego_v, dtype=float)
    up = max(float(follower_v) + a_up * reaction * dt, 0.0)
    n_f = reaction + math.ceil(up / b_f / dt) + 2
    n = max(ego_x_lo.shape[0] - 1, n_f)
    pad = n + 1 - ego_x_lo.shape[0]
    ex = np.concatenate([ego_x_lo, np.full(pad, ego_x_lo[-1] - creep)])
    ev = np.concatenate([ego_v, np.zeros(pad)])
    fx, fv = duty_frames(float(follower_x), float(follower_v), n, dt, b_f, reaction, a_up)
    moving = (np.maximum(np.abs(ev[:-1]), np.abs(ev[1:])) > STANDSTILL) | (
        np.maximum(np.abs(fv[:-1]), np.abs(fv[1:])) > STANDSTILL
    )
    gap = ex[1:] - fx[1:] - clearance - np.maximum(np.abs(ev[1:]), np.abs(fv[1:])) * dt
    return float(np.where(moving, gap, np.inf).min()) if n else math.inf
