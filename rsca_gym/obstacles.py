"""Obstacles on the road and the per-step e_y bounds (the time-varying X_k) they induce.

The car is a rectangle of width ``w`` (``LaneConstraints.vehicle_width``) and length
``car_length`` centred at its CoG, aligned with the road (the paper's model constrains e_y only).
At step t the CoG is at ``s_t = s_0 + vx t ts``. While the car's longitudinal extent overlaps an
obstacle, the e_y constraint passes the obstacle on one side:
``e_y >= y_max + w/2`` (upper side) or ``e_y <= y_min - w/2`` (lower side). Constraints hold at the
sampling instants; ``car_length >= vx ts`` guarantees that every obstacle is seen by at least one
sample (the default 4.5 m covers speeds up to 45 m/s).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .constraints import LaneConstraints
from .schedule import ConstraintSchedule, InfeasibleStartError

__all__ = [
    "DEFAULT_CAR_LENGTH",
    "MAX_ALTERNATIVES",
    "BlockedRoadError",
    "Obstacle",
    "car_positions",
    "choose_side",
    "collides",
    "ey_bounds",
    "lane_corridors",
    "lane_schedule",
    "passing_bounds",
]

DEFAULT_CAR_LENGTH = 4.5  # m
MAX_ALTERNATIVES = 8  # side assignments kept per episode (the widest corridors)


class BlockedRoadError(InfeasibleStartError):
    """No way of passing the obstacles leaves the car a free corridor (the road is blocked)."""


@dataclass(frozen=True)
class Obstacle:
    """A box obstacle: longitudinal start ``s`` (m along the road), ``length`` (m), lateral extent
    ``[y_min, y_max]`` (m from the centre line, positive to the left)."""

    s: float
    length: float
    y_min: float
    y_max: float

    def __post_init__(self) -> None:
        for name in ("s", "length", "y_min", "y_max"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"Obstacle.{name} must be finite, got {getattr(self, name)!r}")
        if self.length <= 0:
            raise ValueError(f"Obstacle.length must be > 0, got {self.length}")
        if self.y_min > self.y_max:
            raise ValueError(f"Obstacle y_min={self.y_min} > y_max={self.y_max}")

    @classmethod
    def centered(cls, s: float, length: float, width: float, offset: float = 0.0) -> Obstacle:
        """An obstacle of ``width`` (m) centred ``offset`` m from the centre line."""
        return cls(s, length, offset - width / 2, offset + width / 2)

    @property
    def width(self) -> float:
        return self.y_max - self.y_min

    def overlaps(self, s_car: np.ndarray | float, car_length: float) -> np.ndarray | bool:
        """Longitudinal overlap of the car (CoG at ``s_car``) with the obstacle."""
        return (s_car + car_length / 2 > self.s) & (s_car - car_length / 2 < self.s + self.length)


def passing_bounds(obstacle: Obstacle, vehicle_width: float) -> tuple[float, float]:
    """``(below, above)`` (m): while the car overlaps ``obstacle`` longitudinally, its CoG must satisfy
    ``e_y <= below`` or ``e_y >= above``.

    The one place these two numbers are computed: the shield's constraint (``ey_bounds``) and the
    env's collision test (``collides``, ``below < e_y < above``) use the same floats, so they
    describe the same closed set (a car exactly on the shield's bound does not collide).
    """
    half_w = vehicle_width / 2
    return obstacle.y_min - half_w, obstacle.y_max + half_w


def car_positions(n_steps: int, vx: float, ts: float, s0: float = 0.0) -> np.ndarray:
    """Road positions (m) of the CoG at steps ``0..n_steps-1`` at constant speed ``vx`` (m/s).

    Shared by the env and the shield, so both evaluate the obstacles at the same floats.
    """
    return s0 + vx * ts * np.arange(n_steps)


def choose_side(obstacles: Sequence[Obstacle], constraints: LaneConstraints) -> str:
    """The overtaking side ("upper" or "lower") with the larger free corridor past the obstacles.

    Sec. V-A: "based on the size and the placement of the obstacle". Ties go to "upper".
    """
    if not obstacles:
        return "upper"
    edge, half_w = constraints.edge_limit, constraints.vehicle_width / 2
    gap_upper = min(edge - (o.y_max + half_w) for o in obstacles)
    gap_lower = min((o.y_min - half_w) + edge for o in obstacles)
    return "upper" if gap_upper >= gap_lower else "lower"


def ey_bounds(
    obstacles: Sequence[Obstacle],
    s0: float,
    vx: float,
    ts: float,
    n_steps: int,
    constraints: LaneConstraints,
    side: str,
    car_length: float = DEFAULT_CAR_LENGTH,
) -> tuple[np.ndarray, np.ndarray]:
    """e_y bounds ``(lb, ub)``, each ``(n_steps,)``, for steps ``t = 0..n_steps-1`` (m)."""
    if side not in ("upper", "lower"):
        raise ValueError(f"side must be 'upper' or 'lower', got {side!r}")
    edge = constraints.edge_limit
    s = car_positions(n_steps, vx, ts, s0)
    lb = np.full(n_steps, -edge)
    ub = np.full(n_steps, edge)
    for o in obstacles:
        on = o.overlaps(s, car_length)
        below, above = passing_bounds(o, constraints.vehicle_width)
        if side == "upper":
            lb[on] = np.maximum(lb[on], above)
        else:
            ub[on] = np.minimum(ub[on], below)
    return lb, ub


def collides(e_y: float, s_car: float, obstacles: Sequence[Obstacle], vehicle_width: float, car_length: float) -> bool:
    """True if the car's footprint overlaps any obstacle (either side, the true non-convex test).

    Open intervals: touching an obstacle, or riding exactly on ``passing_bounds``, is no collision.
    """
    for o in obstacles:
        if o.overlaps(s_car, car_length):
            below, above = passing_bounds(o, vehicle_width)
            if below < e_y < above:
                return True
    return False


def _state_bounds(constraints: LaneConstraints, ts: float, lb_e: np.ndarray, ub_e: np.ndarray):
    X = constraints.state_box(ts)
    n = lb_e.shape[0]
    lb, ub = np.tile(X.lb, (n, 1)), np.tile(X.ub, (n, 1))
    lb[:, 0], ub[:, 0] = lb_e, ub_e
    return lb, ub


def lane_schedule(
    constraints: LaneConstraints,
    ts: float,
    vx: float,
    n_steps: int,
    obstacles: Sequence[Obstacle] = (),
    psi: np.ndarray | None = None,
    s0: float = 0.0,
    side: str | None = None,
    car_length: float = DEFAULT_CAR_LENGTH,
) -> ConstraintSchedule:
    """The paper's rule: one ``ConstraintSchedule`` with every obstacle passed on one ``side``
    ("upper" or "lower", chosen by ``choose_side`` when ``None``) and plans ending in that side's
    terminal set only (Sec. V-A). ``lane_corridors`` is the general rule.

    ``psi``: psi_dot_des per step (rad/s, shape ``(n_steps,)``), zero (straight) by default.
    """
    side = choose_side(obstacles, constraints) if side is None else side
    lb_e, ub_e = ey_bounds(obstacles, s0, vx, ts, n_steps, constraints, side, car_length)
    lb, ub = _state_bounds(constraints, ts, lb_e, ub_e)
    psi = np.zeros(n_steps) if psi is None else np.asarray(psi, dtype=float).reshape(n_steps)
    return ConstraintSchedule(lb, ub, psi, side, label=side)


def lane_corridors(
    constraints: LaneConstraints,
    ts: float,
    vx: float,
    n_steps: int,
    obstacles: Sequence[Obstacle] = (),
    psi: np.ndarray | None = None,
    s0: float = 0.0,
    car_length: float = DEFAULT_CAR_LENGTH,
    *,
    min_width: float = 0.0,
    max_alternatives: int = MAX_ALTERNATIVES,
) -> tuple[ConstraintSchedule, ...]:
    """The alternatives of a lane-keeping episode: one ``ConstraintSchedule`` per way of passing
    the obstacles (each obstacle above or below), any terminal set allowed.

    The free road is not convex, so each alternative fixes a side per obstacle (a *side
    assignment*) and is then a box per step. Assignments are searched depth first over the
    obstacles in order along the road, pruning as soon as a step's corridor is narrower than
    ``min_width`` (m; the adapter passes the tube's e_y extent, so the tightened corridor is not
    empty); the survivors are ranked by their narrowest corridor (widest first; ties keep the
    order "above" before "below") and the first ``max_alternatives`` are kept. Labels name the
    assignment, e.g. ``"0:above 1:below"`` (obstacles indexed as given, only those the car meets).

    Raises ``BlockedRoadError`` naming the blocking step and obstacles if no assignment is left.
    """
    if max_alternatives < 1:
        raise ValueError(f"max_alternatives must be >= 1, got {max_alternatives!r}")
    edge = constraints.edge_limit
    s = car_positions(n_steps, vx, ts, s0)
    met = []  # (index, overlap mask, below, above) of the obstacles the car meets
    for i, o in enumerate(obstacles):
        on = np.asarray(o.overlaps(s, car_length), dtype=bool)
        if on.any():
            met.append((i, on, *passing_bounds(o, constraints.vehicle_width)))
    met.sort(key=lambda m: int(np.argmax(m[1])))
    found: list[tuple[float, int, str, np.ndarray, np.ndarray]] = []
    lb0, ub0 = np.full(n_steps, -edge), np.full(n_steps, edge)

    def search(j: int, lb: np.ndarray, ub: np.ndarray, label: tuple[str, ...]) -> None:
        if len(found) >= 8 * max_alternatives:
            return
        if j == len(met):
            found.append((float(np.min(ub - lb)), len(found), " ".join(label), lb, ub))
            return
        i, on, below, above = met[j]
        for side in ("above", "below"):
            lb2, ub2 = lb.copy(), ub.copy()
            if side == "above":
                lb2[on] = np.maximum(lb2[on], above)
            else:
                ub2[on] = np.minimum(ub2[on], below)
            if np.all(ub2[on] - lb2[on] >= min_width):
                search(j + 1, lb2, ub2, (*label, f"{i}:{side}"))

    search(0, lb0, ub0, ())
    if not found:
        raise BlockedRoadError(_blocked_reason(met, s, edge, min_width, car_length))
    found.sort(key=lambda f: (-f[0], f[1]))
    psi = np.zeros(n_steps) if psi is None else np.asarray(psi, dtype=float).reshape(n_steps)
    out = []
    for _, _, label, lb_e, ub_e in found[:max_alternatives]:
        lb, ub = _state_bounds(constraints, ts, lb_e, ub_e)
        out.append(ConstraintSchedule(lb, ub, psi.copy(), None, label=label))
    return tuple(out)


def _blocked_reason(met, s: np.ndarray, edge: float, min_width: float, car_length: float) -> str:
    """Name the first step at which the obstacles leave no gap of ``min_width`` (m) for the car."""
    for t in range(s.shape[0]):
        blocks = sorted((below, above, i) for i, on, below, above in met if on[t])
        if not blocks:
            continue
        gaps, lo = [], -edge
        for below, above, _ in blocks:
            gaps.append(min(below, edge) - lo)
            lo = max(lo, above)
        gaps.append(edge - lo)
        if max(gaps) < min_width:
            names = ", ".join(f"{i}" for _, _, i in blocks)
            return (
                f"the road is blocked at s = {s[t]:.1f} m (step {t}): obstacle(s) {names} leave no gap of "
                f"{min_width:.2f} m (the tube's width) for the car's centre between the edges at ±{edge:.2f} m"
            )
    names = ", ".join(str(i) for i, *_ in met)
    return (
        f"no way of passing obstacles {names} leaves a corridor of {min_width:.2f} m: some must be passed on both sides"
    )
