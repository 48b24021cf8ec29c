"""Obstacles on the road, static or moving along it, and their set-based prediction.

The car is a rectangle of width ``w`` (``LaneConstraints.vehicle_width``) and length
``car_length`` centred at its CoG, aligned with the road (the paper's model constrains e_y only).
At step t the CoG is at ``s_t = s_0 + vx t ts``. An obstacle is a box ``[s, s + length] x
[y_min, y_max]`` that keeps its lateral position (a vehicle in its lane) and moves along the road
at a speed in ``[v_lo, v_hi]`` (m/s, ``speed_range``; a parked box has speed 0). While the car's
longitudinal extent overlaps the obstacle's, the car must pass it on one side:
``e_y >= y_max + w/2`` or ``e_y <= y_min - w/2`` (``passing_bounds``). Constraints hold at the
sampling instants; ``car_length >= vx ts`` guarantees that every static obstacle is seen by at
least one sample (the default 4.5 m covers speeds up to 45 m/s).

Set-based prediction (``predict_occupancy``). Observed at step t0 with its rear at ``s_0``, an
obstacle's rear at a later step t lies in ``[s_0 + v_lo (t - t0) ts, s_0 + v_hi (t - t0) ts]``
for every speed history in its range (the rear moves by between ``v_lo ts`` and ``v_hi ts`` a
step), so its *occupancy* is the interval ``[s_0 + v_lo (t - t0) ts, s_0 + v_hi (t - t0) ts +
length]``, widened by ``OCCUPANCY_MARGIN`` (1e-6 m, far above the rounding of positions summed
over an episode, ~1e-12 m) on both ends.

Refreshing it is sound (``refresh_occupancy``). If the obstacle's speeds stayed in range, its rear
observed at step t1 > t0 satisfies ``s_0 + v_lo (t1 - t0) ts <= s_1 <= s_0 + v_hi (t1 - t0) ts``;
then for every t >= t1, ``s_1 + v_lo (t - t1) ts >= s_0 + v_lo (t - t0) ts`` and ``s_1 + v_hi
(t - t1) ts <= s_0 + v_hi (t - t0) ts``, so the refreshed occupancy is a subset of the previous
one at every future step. The free road only grows, every stored plan stays feasible in its
corridor, and every terminal set admissible before stays admissible. In floating point the
inequalities could fail by an ulp, so the refresh intersects the new interval with the old one,
which makes the subset property exact. An observed rear outside the previous prediction (beyond
its margin) is an *assumption breach*: the obstacle left its declared speed range; the refresh
then restarts from the observation and reports the breach.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DEFAULT_CAR_LENGTH",
    "OCCUPANCY_MARGIN",
    "Obstacle",
    "Occupancy",
    "car_positions",
    "collides",
    "passing_bounds",
    "predict_occupancy",
    "refresh_occupancy",
]

DEFAULT_CAR_LENGTH = 4.5  # m
OCCUPANCY_MARGIN = 1e-6  # m, each end of a moving obstacle's predicted interval


@dataclass(frozen=True)
class Obstacle:
    """A box obstacle: longitudinal start (rear) ``s`` (m along the road at step 0), ``length``
    (m), lateral extent ``[y_min, y_max]`` (m from the centre line, positive to the left).

    ``speed`` (m/s, >= 0): its speed along the road; ``speed_range`` ``(v_lo, v_hi)``: the speeds the
    shield must be robust to (``None``: exactly ``speed``; the range must contain ``speed``).
    ``clearance`` (m): how far the car's CoG must stay from it laterally (default ``None``: half the
    car's width; 0 for a region only the CoG must avoid, e.g. a gap in the road surface).
    """

    s: float
    length: float
    y_min: float
    y_max: float
    speed: float = 0.0
    speed_range: tuple[float, float] | None = None
    clearance: float | None = None

    def __post_init__(self) -> None:
        for name in ("s", "length", "y_min", "y_max", "speed"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"Obstacle.{name} must be finite, got {getattr(self, name)!r}")
        if self.length <= 0:
            raise ValueError(f"Obstacle.length must be > 0, got {self.length}")
        if self.y_min > self.y_max:
            raise ValueError(f"Obstacle y_min={self.y_min} > y_max={self.y_max}")
        if self.clearance is not None and not (math.isfinite(self.clearance) and self.clearance >= 0):
            raise ValueError(f"Obstacle.clearance must be >= 0 m or None, got {self.clearance!r}")
        if self.speed < 0:
            raise ValueError(f"Obstacle.speed must be >= 0 m/s (along the road), got {self.speed}")
        if self.speed_range is not None:
            lo, hi = (float(v) for v in self.speed_range)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= self.speed <= hi):
                raise ValueError(
                    f"Obstacle.speed_range must be (lo, hi) with 0 <= lo <= speed = {self.speed} <= hi, "
                    f"got {self.speed_range!r}"
                )
            object.__setattr__(self, "speed_range", (lo, hi))

    @classmethod
    def centered(
        cls,
        s: float,
        length: float,
        width: float,
        offset: float = 0.0,
        *,
        speed: float = 0.0,
        speed_range: tuple[float, float] | None = None,
    ) -> Obstacle:
        """An obstacle of ``width`` (m) centred ``offset`` m from the centre line."""
        return cls(s, length, offset - width / 2, offset + width / 2, speed, speed_range)

    @property
    def width(self) -> float:
        return self.y_max - self.y_min

    @property
    def v_lo(self) -> float:
        """Least speed the shield assumes (m/s)."""
        return self.speed if self.speed_range is None else self.speed_range[0]

    @property
    def v_hi(self) -> float:
        """Largest speed the shield assumes (m/s)."""
        return self.speed if self.speed_range is None else self.speed_range[1]

    @property
    def moving(self) -> bool:
        return self.v_hi > 0.0

    def overlaps(self, s_car: np.ndarray | float, car_length: float) -> np.ndarray | bool:
        """Longitudinal overlap of the car (CoG at ``s_car``) with the obstacle at its start position."""
        return (s_car + car_length / 2 > self.s) & (s_car - car_length / 2 < self.s + self.length)


def passing_bounds(obstacle: Obstacle, vehicle_width: float) -> tuple[float, float]:
    """``(below, above)`` (m): while the car overlaps ``obstacle`` longitudinally, its CoG must satisfy
    ``e_y <= below`` or ``e_y >= above``.

    The one place these two numbers are computed: the shield's constraint (``corridors``) and the
    env's collision test (``collides``, ``below < e_y < above``) use the same floats, so they
    describe the same closed set (a car exactly on the shield's bound does not collide).
    """
    half_w = vehicle_width / 2 if obstacle.clearance is None else obstacle.clearance
    return obstacle.y_min - half_w, obstacle.y_max + half_w


def car_positions(n_steps: int, vx: float, ts: float, s0: float = 0.0) -> np.ndarray:
    """Road positions (m) of the CoG at steps ``0..n_steps-1`` at constant speed ``vx`` (m/s).

    Shared by the env and the shield, so both evaluate the obstacles at the same floats.
    """
    return s0 + vx * ts * np.arange(n_steps)


@dataclass(frozen=True)
class Occupancy:
    """Where each obstacle may be along the road: ``rear``, ``front`` (M, T) in m at steps 0..T-1.

    Obstacle i may occupy ``(rear[i, t], front[i, t])`` at step t (a superset of its true extent
    while its speeds stay in range); its rear itself lies in ``[rear[i, t], rear_max[i, t]]``
    (kept separately: ``front - length`` may round below the rear). ``t0``: the step of the
    observation it was predicted from.
    """

    rear: np.ndarray
    front: np.ndarray
    rear_max: np.ndarray
    t0: int = 0

    def contains_rears(self, rears: np.ndarray, t: int) -> np.ndarray:
        """``(M,)``: does each observed rear (m) lie in its predicted interval at step t (NaN: no)."""
        return (rears >= self.rear[:, t]) & (rears <= self.rear_max[:, t])

    def overlaps(self, s_car: np.ndarray, car_length: float) -> np.ndarray:
        """``(M, T)``: the car (CoG at ``s_car[t]``) may overlap obstacle i at step t."""
        return (s_car + car_length / 2 > self.rear) & (s_car - car_length / 2 < self.front)


def predict_occupancy(
    obstacles: Sequence[Obstacle],
    n_steps: int,
    ts: float,
    *,
    rears: np.ndarray | None = None,
    t0: int = 0,
    margin: float = OCCUPANCY_MARGIN,
) -> Occupancy:
    """The reachable occupancy of each obstacle over steps ``0..n_steps-1`` from its rear observed at
    step ``t0`` (``rears`` (M,), m; default: ``Obstacle.s`` at t0 = 0). Static obstacles (speed 0,
    no range) keep their box exactly; for moving ones see the module docstring. Steps before t0
    hold the observation (they are in the past; the filters never plan there)."""
    M = len(obstacles)
    rears = np.array([o.s for o in obstacles], dtype=float) if rears is None else np.asarray(rears, dtype=float)
    if rears.shape != (M,):
        raise ValueError(f"rears must have shape ({M},), got {rears.shape}")
    dt = np.maximum(np.arange(n_steps) - t0, 0) * ts  # (T,)
    v_lo = np.array([o.v_lo for o in obstacles], dtype=float)[:, None]
    v_hi = np.array([o.v_hi for o in obstacles], dtype=float)[:, None]
    length = np.array([o.length for o in obstacles], dtype=float)[:, None]
    moving = (v_hi > 0)[:, 0]
    pad = np.where(moving, margin, 0.0)[:, None]
    rear = (rears[:, None] + v_lo * dt[None, :] - pad).reshape(M, n_steps)
    rear_max = (rears[:, None] + v_hi * dt[None, :] + pad).reshape(M, n_steps)
    front = (rear_max + length).reshape(M, n_steps)
    return Occupancy(rear, front, rear_max, t0)


def refresh_occupancy(
    previous: Occupancy,
    obstacles: Sequence[Obstacle],
    rears: np.ndarray,
    t1: int,
    ts: float,
    margin: float = OCCUPANCY_MARGIN,
) -> tuple[Occupancy, np.ndarray]:
    """The occupancy predicted again from the rears observed at step ``t1`` (``rears`` (M,), m).

    Returns ``(occupancy, breach)``; ``breach`` (M,) is true for an obstacle whose observed rear
    lies outside ``previous`` at t1 (it left its declared speed range). Where there is no breach the
    result is ``fresh ∩ previous`` at every step, hence a subset of ``previous`` (module docstring);
    a breaching obstacle restarts from its observation.
    """
    rears = np.asarray(rears, dtype=float)
    T = previous.rear.shape[1]
    fresh = predict_occupancy(obstacles, T, ts, rears=rears, t0=t1, margin=margin)
    breach = ~previous.contains_rears(rears, min(t1, T - 1))
    keep = ~breach[:, None]
    rear = np.where(keep, np.maximum(fresh.rear, previous.rear), fresh.rear)
    front = np.where(keep, np.minimum(fresh.front, previous.front), fresh.front)
    rear_max = np.where(keep, np.minimum(fresh.rear_max, previous.rear_max), fresh.rear_max)
    return Occupancy(rear, front, rear_max, t1), breach


def collides(e_y: float, s_car: float, obstacles: Sequence[Obstacle], vehicle_width: float, car_length: float) -> bool:
    """True if the car's footprint overlaps any obstacle at its start position (either side, the
    true non-convex test).

    Open intervals: touching an obstacle, or riding exactly on ``passing_bounds``, is no collision.
    """
    for o in obstacles:
        if o.overlaps(s_car, car_length):
            below, above = passing_bounds(o, vehicle_width)
            if below < e_y < above:
                return True
    return False
