"""Obstacles -> the alternatives of the time-varying state constraint X_t (lane keeping).

The free road around obstacles is not convex: each obstacle is passed above or below. A *side
assignment* fixes one side per obstacle and turns the free road into a box per step (a convex
corridor); ``lane_corridors`` returns one ``ConstraintSchedule`` per feasible assignment (the
filters plan in whichever admits a verified plan), ``lane_schedule`` the paper's single side.
Obstacles may move: their longitudinal extent per step is an ``Occupancy`` (``obstacles.py``),
and ``corridor_bounds`` recomputes the corridors of given assignments from a refreshed one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .constraints import LaneConstraints
from .obstacles import (
    DEFAULT_CAR_LENGTH,
    Obstacle,
    Occupancy,
    car_positions,
    passing_bounds,
    predict_occupancy,
)
from .schedule import ConstraintSchedule, InfeasibleStartError

__all__ = [
    "MAX_ALTERNATIVES",
    "BlockedRoadError",
    "choose_side",
    "corridor_bounds",
    "ey_bounds",
    "lane_corridors",
    "lane_schedule",
    "parse_sides",
]

MAX_ALTERNATIVES = 8  # side assignments kept per episode (the widest corridors)
_SEARCHED = 64  # side assignments examined at most (depth first) before ranking


class BlockedRoadError(InfeasibleStartError):
    """No way of passing the obstacles leaves the car a free corridor (the road is blocked)."""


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


def _overlaps(
    obstacles, occupancy: Occupancy | None, s, ts: float, car_length: float, swept: bool = False
) -> np.ndarray:
    """``(M, T)``: may the car overlap obstacle i at step t (its predicted occupancy). ``s``: the
    car's CoG per step (T,), or an interval ``(lo, hi)`` of them when its progress is uncertain.

    ``swept``: over the whole step ``[t, t + ts]`` instead of at its sampling instant: the car's
    extent sweeps ``[lo_t - L/2, hi_{t+1} + L/2]`` and the obstacle's ``[rear_t, front_{t+1}]``
    (rears and fronts only move forwards, speeds being >= 0), so a car or obstacle of any length
    and speed is seen (the last step keeps its instant)."""
    lo, hi = (s, s) if isinstance(s, np.ndarray) else s
    T = lo.shape[0]
    if occupancy is None:
        occupancy = predict_occupancy(obstacles, T, ts)
    if occupancy.rear.shape != (len(obstacles), T):
        raise ValueError(f"occupancy has shape {occupancy.rear.shape}, expected ({len(obstacles)}, {T})")
    half = car_length / 2
    on = (hi + half > occupancy.rear) & (lo - half < occupancy.front)
    if swept and T > 1:
        on[:, :-1] = (hi[1:] + half > occupancy.rear[:, :-1]) & (lo[:-1] - half < occupancy.front[:, 1:])
    return on


def corridor_bounds(
    sides: dict[int, str],
    obstacles: Sequence[Obstacle],
    overlaps: np.ndarray,
    constraints: LaneConstraints,
) -> tuple[np.ndarray, np.ndarray]:
    """e_y bounds ``(lb, ub)`` (T,) of one side assignment ``{obstacle index: "above" | "below"}``
    given the overlap table ``(M, T)`` (obstacles missing from ``sides`` are never met)."""
    edge = constraints.edge_limit
    T = overlaps.shape[1]
    lb, ub = np.full(T, -edge), np.full(T, edge)
    for i, side in sides.items():
        on = overlaps[i]
        below, above = passing_bounds(obstacles[i], constraints.vehicle_width)
        if side == "above":
            lb[on] = np.maximum(lb[on], above)
        elif side == "below":
            ub[on] = np.minimum(ub[on], below)
        else:
            raise ValueError(f"side must be 'above' or 'below', got {side!r}")
    return lb, ub


def parse_sides(label: str) -> dict[int, str]:
    """The side assignment named by a ``lane_corridors`` label, e.g. ``"0:above 2:below"``."""
    out = {}
    for part in label.split():
        i, side = part.split(":")
        out[int(i)] = side
    return out


def _label(sides: dict[int, str]) -> str:
    return " ".join(f"{i}:{s}" for i, s in sides.items())


def ey_bounds(
    obstacles: Sequence[Obstacle],
    s0: float,
    vx: float,
    ts: float,
    n_steps: int,
    constraints: LaneConstraints,
    side: str,
    car_length: float = DEFAULT_CAR_LENGTH,
    occupancy: Occupancy | None = None,
    swept: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """e_y bounds ``(lb, ub)``, each ``(n_steps,)``, with every obstacle passed on ``side``
    ("upper" or "lower"), for steps ``t = 0..n_steps-1`` (m); ``swept``: over each step
    ``[t, t + ts]`` (continuous time) instead of at its instant."""
    if side not in ("upper", "lower"):
        raise ValueError(f"side must be 'upper' or 'lower', got {side!r}")
    s = car_positions(n_steps, vx, ts, s0)
    on = _overlaps(obstacles, occupancy, s, ts, car_length, swept)
    which = "above" if side == "upper" else "below"
    return corridor_bounds(dict.fromkeys(range(len(obstacles)), which), obstacles, on, constraints)


def _state_bounds(constraints: LaneConstraints, ts: float, lb_e: np.ndarray, ub_e: np.ndarray, X=None):
    """``(T, n)`` state bounds: X's bounds with e_y (component 0) replaced per step."""
    X = constraints.state_box(ts) if X is None else X
    T = lb_e.shape[0]
    lb, ub = np.empty((T, X.lb.shape[0])), np.empty((T, X.lb.shape[0]))
    lb[:], ub[:] = X.lb, X.ub
    lb[:, 0], ub[:, 0] = lb_e, ub_e
    return lb, ub


def _psi(psi: np.ndarray | None, n_steps: int) -> np.ndarray:
    return np.zeros(n_steps) if psi is None else np.asarray(psi, dtype=float).reshape(n_steps)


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
    continuous: bool = False,
) -> ConstraintSchedule:
    """The paper's rule: one ``ConstraintSchedule`` with every obstacle passed on one ``side``
    ("upper" or "lower", chosen by ``choose_side`` when ``None``) and plans ending in that side's
    terminal set only (Sec. V-A). ``lane_corridors`` is the general rule.

    ``psi``: psi_dot_des per step (rad/s, shape ``(n_steps,)``), zero (straight) by default.
    ``continuous``: rows bound e_y over each whole step (swept obstacles, ``between=(0,)``).
    """
    side = choose_side(obstacles, constraints) if side is None else side
    lb_e, ub_e = ey_bounds(obstacles, s0, vx, ts, n_steps, constraints, side, car_length, swept=continuous)
    lb, ub = _state_bounds(constraints, ts, lb_e, ub_e)
    return ConstraintSchedule(lb, ub, _psi(psi, n_steps), side, label=side, between=(0,) if continuous else ())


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
    occupancy: Occupancy | None = None,
    labels: Sequence[str] | None = None,
    min_width: float = 0.0,
    max_alternatives: int = MAX_ALTERNATIVES,
    car_s: tuple[np.ndarray, np.ndarray] | None = None,
    state_box=None,
    continuous: bool = False,
) -> tuple[ConstraintSchedule, ...]:
    """The alternatives of a lane-keeping episode: one ``ConstraintSchedule`` per way of passing
    the obstacles (each obstacle above or below), any terminal set allowed.

    The free road is not convex, so each alternative fixes a side per obstacle (a *side
    assignment*) and is then a box per step. Assignments are searched depth first over the
    obstacles in the order the car meets them, pruning as soon as a step's corridor is narrower
    than ``min_width`` (m; the adapter passes the tube's e_y extent, so the tightened corridor is
    not empty); at most 64 are examined, ranked by their narrowest corridor (widest first; ties
    keep "above" before "below") and the first ``max_alternatives`` are kept. Labels name the
    assignment, e.g. ``"0:above 1:below"`` (obstacles indexed as given, only those the car meets).

    ``occupancy``: where the obstacles may be at each step (default: predicted from their speeds
    and ranges, ``predict_occupancy``). ``labels``: recompute exactly these assignments (a refresh
    of the episode's alternatives keeps them: corridors only grow, see ``obstacles.py``).
    ``car_s``: an interval ``(lo, hi)`` (T,) of the car's CoG per step when its progress along the
    road is uncertain (default ``s0 + vx t ts`` exactly); ``state_box``: the state set X whose
    first component is e_y (default ``constraints.state_box(ts)``, the lane-keeping model's).
    ``continuous``: each row bounds e_y over the whole step ``[t, t + ts]``: obstacles are swept
    over it (``_overlaps``) and the schedules carry ``between=(0,)`` (the filters then check the
    motion between samples, ``between.py``); default: the sampling instants only (the paper).

    Raises ``BlockedRoadError`` naming the blocking step and obstacles if no assignment is left.
    """
    if max_alternatives < 1:
        raise ValueError(f"max_alternatives must be >= 1, got {max_alternatives!r}")
    s_car: np.ndarray = car_positions(n_steps, vx, ts, s0) if car_s is None else car_s[0]
    on = _overlaps(obstacles, occupancy, s_car if car_s is None else car_s, ts, car_length, swept=continuous)
    psi = _psi(psi, n_steps)
    state_box = constraints.state_box(ts) if state_box is None else state_box
    between = (0,) if continuous else ()
    if labels is not None:
        out = []
        for label in labels:
            lb_e, ub_e = corridor_bounds(parse_sides(label), obstacles, on, constraints)
            lb, ub = _state_bounds(constraints, ts, lb_e, ub_e, state_box)
            out.append(ConstraintSchedule(lb, ub, psi, None, label=label, between=between))
        return tuple(out)
    met = [i for i in range(len(obstacles)) if on[i].any()]
    met.sort(key=lambda i: int(np.argmax(on[i])))
    found = _search_sides(obstacles, met, on, constraints, n_steps, min_width)
    if not found:
        raise BlockedRoadError(_blocked_reason(obstacles, met, on, s_car, constraints, min_width))
    found.sort(key=lambda f: (-f[0], f[1]))
    out = []
    for _, _, sides, lb_e, ub_e in found[:max_alternatives]:
        lb, ub = _state_bounds(constraints, ts, lb_e, ub_e, state_box)
        out.append(
            ConstraintSchedule(lb, ub, psi.copy(), None, label=_label(dict(sorted(sides.items()))), between=between)
        )
    return tuple(out)


def _search_sides(
    obstacles, met: list[int], on: np.ndarray, constraints: LaneConstraints, n_steps: int, min_width: float
):
    """Side assignments depth first over the obstacles ``met`` (in the order the car meets them),
    pruned where a corridor is narrower than ``min_width`` (m), at most ``_SEARCHED`` of them:
    ``(narrowest width, order, sides, lb, ub)`` per complete assignment."""
    bounds = [passing_bounds(obstacles[i], constraints.vehicle_width) for i in met]
    edge = constraints.edge_limit
    found: list[tuple[float, int, dict, np.ndarray, np.ndarray]] = []

    def search(j: int, lb: np.ndarray, ub: np.ndarray, sides: dict[int, str]) -> None:
        if len(found) >= _SEARCHED:
            return
        if j == len(met):
            found.append((float(np.min(ub - lb)), len(found), dict(sides), lb, ub))
            return
        i = met[j]
        mask = on[i]
        below, above = bounds[j]
        for side in ("above", "below"):
            lb2, ub2 = lb.copy(), ub.copy()
            if side == "above":
                lb2[mask] = np.maximum(lb2[mask], above)
            else:
                ub2[mask] = np.minimum(ub2[mask], below)
            if np.all(ub2[mask] - lb2[mask] >= min_width):
                search(j + 1, lb2, ub2, {**sides, i: side})

    search(0, np.full(n_steps, -edge), np.full(n_steps, edge), {})
    return found


def _blocked_reason(obstacles, met, on, s: np.ndarray, constraints: LaneConstraints, min_width: float) -> str:
    """Name the first step at which the obstacles leave no gap of ``min_width`` (m) for the car."""
    edge = constraints.edge_limit
    for t in range(s.shape[0]):
        blocks = sorted((*passing_bounds(obstacles[i], constraints.vehicle_width), i) for i in met if on[i, t])
        if not blocks:
            continue
        gaps, lo = [], -edge
        for below, above, _ in blocks:
            gaps.append(min(below, edge) - lo)
            lo = max(lo, above)
        gaps.append(edge - lo)
        if max(gaps) < min_width:
            names = ", ".join(str(i) for _, _, i in sorted(blocks, key=lambda b: b[2]))
            return (
                f"the road is blocked at s = {s[t]:.1f} m (step {t}): obstacle(s) {names} leave no gap of "
                f"{min_width:.2f} m (the tube's width) for the car's centre between the edges at ±{edge:.2f} m"
            )
    names = ", ".join(str(i) for i in met)
    return (
        f"no way of passing obstacles {names} leaves a corridor of {min_width:.2f} m: some must be passed on both sides"
    )
