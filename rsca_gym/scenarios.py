"""Obstacle-avoidance scenarios: the paper's distribution (Sec. VI) and its showcase.

A ``Scenario`` fixes everything an episode needs: speed, disturbance level, obstacles, initial
state, road curvature and length. ``LaneKeepingEnv.reset(options={"scenario": sc})`` plays it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from .obstacles import Obstacle

__all__ = [
    "FAMILIES",
    "LANES",
    "LAYOUTS",
    "PAPER_LEVELS",
    "Scenario",
    "boxed_in_scenarios",
    "dense_scenarios",
    "gap_scenarios",
    "multi_obstacle_scenarios",
    "paper_scenarios",
    "sample_boxed_in_scenario",
    "sample_dense_scenario",
    "sample_gap_scenario",
    "sample_multi_obstacle_scenario",
    "sample_paper_scenario",
    "sample_slalom_scenario",
    "sample_traffic_scenario",
    "showcase_scenario",
    "slalom_scenarios",
    "traffic_scenarios",
]

PAPER_LEVELS = (1e-2, 1e-3, 1e-4)


@dataclass(frozen=True)
class Scenario:
    """One episode's set-up (SI units).

    ``curvature``: piecewise-constant road curvature as ``((s_start, kappa), ...)`` in (m, 1/m),
    sorted by ``s_start``; the road is straight before the first piece. ``road_length``: the
    episode ends (``truncated``) when the car's CoG passes it; ``None`` means 40 m past the last
    obstacle (150 m without obstacles). ``x0``: initial ``[e_y, de_y, e_psi, de_psi]``.
    """

    speed: float = 12.0
    disturbance_bound: float = 1e-2
    obstacles: tuple[Obstacle, ...] = ()
    x0: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    curvature: tuple[tuple[float, float], ...] = ()
    road_length: float | None = None
    name: str = ""
    meta: dict = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and 0 < self.speed):
            raise ValueError(f"Scenario.speed must be a positive finite speed in m/s, got {self.speed!r}")
        if not (math.isfinite(self.disturbance_bound) and self.disturbance_bound >= 0):
            raise ValueError(f"Scenario.disturbance_bound must be >= 0, got {self.disturbance_bound!r}")
        if len(self.x0) != 4 or not all(math.isfinite(v) for v in self.x0):
            raise ValueError(f"Scenario.x0 must be 4 finite numbers, got {self.x0!r}")
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        for i, o in enumerate(self.obstacles):
            if not isinstance(o, Obstacle):
                raise TypeError(f"Scenario.obstacles[{i}] must be an Obstacle, got {type(o).__name__}")
        try:
            pieces = tuple((float(s), float(k)) for s, k in self.curvature)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"Scenario.curvature must be ((s_start, kappa), ...) in (m, 1/m), got {self.curvature!r}"
            ) from exc
        for i, (s, k) in enumerate(pieces):
            if not (math.isfinite(s) and math.isfinite(k)):
                raise ValueError(
                    f"Scenario.curvature[{i}] = ({s!r}, {k!r}) must be finite (s_start in m, kappa in 1/m)"
                )
        object.__setattr__(self, "curvature", pieces)
        if self.road_length is not None and not (math.isfinite(self.road_length) and self.road_length > 0):
            raise ValueError(
                f"Scenario.road_length must be a positive finite length in m or None, got {self.road_length!r}"
            )
        starts = [s for s, _ in self.curvature]
        if starts != sorted(starts):
            raise ValueError(f"Scenario.curvature pieces must be sorted by s_start, got {self.curvature!r}")

    @property
    def length(self) -> float:
        """Road length in m (the default rule applied)."""
        if self.road_length is not None:
            return float(self.road_length)
        if not self.obstacles:
            return 150.0
        return max(o.s + o.length for o in self.obstacles) + 40.0

    def kappa(self, s: np.ndarray) -> np.ndarray:
        """Curvature (1/m) at road positions ``s`` (m)."""
        s = np.asarray(s, dtype=float)
        out = np.zeros_like(s)
        for start, k in self.curvature:
            out = np.where(s >= start, k, out)
        return out

    def max_abs_curvature(self) -> float:
        return max((abs(k) for _, k in self.curvature), default=0.0)


def showcase_scenario(disturbance_bound: float = 1e-2) -> Scenario:
    """The paper's figure: obstacle 50 m ahead on the centre line, 12 m/s, car on the centre line.

    The paper gives no obstacle size for it; we use a car-sized 2.0 m x 5.0 m obstacle.
    """
    return Scenario(
        speed=12.0,
        disturbance_bound=disturbance_bound,
        obstacles=(Obstacle.centered(50.0, 5.0, 2.0),),
        name="showcase",
    )


def _round_speed(v: float, resolution: float, lo: float, hi: float) -> float:
    """``v`` rounded to a multiple of ``resolution`` (m/s; 0 keeps it) and clamped to [lo, hi]."""
    if resolution > 0:
        v = round(round(v / resolution) * resolution, 6)
    return min(max(v, lo), hi)


def sample_paper_scenario(rng: np.random.Generator, level: float, speed_resolution: float = 0.1) -> Scenario:
    """One draw from the paper's distribution at disturbance ``level``.

    Obstacle width U(0.1, 2.5) m and length U(1, 10) m on the centre line, speed U(5, 20) m/s
    (rounded to ``speed_resolution`` so designs can be cached and shared), obstacle start
    U(40, 80) m ahead of the car, car on the centre line.
    """
    width = float(rng.uniform(0.1, 2.5))
    length = float(rng.uniform(1.0, 10.0))
    speed = float(rng.uniform(5.0, 20.0))
    speed = _round_speed(speed, speed_resolution, 5.0, 20.0)
    s_obs = float(rng.uniform(40.0, 80.0))
    return Scenario(
        speed=speed,
        disturbance_bound=level,
        obstacles=(Obstacle.centered(s_obs, length, width),),
        meta={"obstacle_width": width, "obstacle_length": length},
    )


class PaperScenarioSampler:
    """``sampler(rng) -> Scenario`` for ``LaneKeepingEnv(scenario_sampler=...)`` (training, tests).

    Draws the paper's distribution (``family="paper"``) or another family of this module
    ("multi": ``sample_multi_obstacle_scenario``); ``level`` fixes the disturbance level (default:
    one of the three at random), ``speeds`` restricts the speed to a finite set, ``speed_range``
    (lo, hi) replaces U(5, 20); speeds are rounded to ``speed_resolution`` (m/s) so designs are
    shared.
    """

    def __init__(
        self,
        level: float | None = None,
        speeds: tuple[float, ...] | None = None,
        speed_resolution: float = 0.1,
        speed_range: tuple[float, float] | None = None,
        family: str = "paper",
    ):
        if speed_range is not None and not (0 < speed_range[0] <= speed_range[1]):
            raise ValueError(f"speed_range must be (lo, hi) with 0 < lo <= hi, got {speed_range!r}")
        if family not in SAMPLERS:
            raise ValueError(f"family must be one of {sorted(SAMPLERS)}, got {family!r}")
        self.level, self.speeds, self.speed_resolution = level, speeds, speed_resolution
        self.speed_range, self.family = speed_range, family

    def __call__(self, rng: np.random.Generator) -> Scenario:
        level = self.level if self.level is not None else float(rng.choice(PAPER_LEVELS))
        sc = SAMPLERS[self.family](rng, level, self.speed_resolution)
        if self.speeds is not None:
            sc = replace(sc, speed=float(rng.choice(self.speeds)))
        elif self.speed_range is not None:
            lo, hi = self.speed_range
            sc = replace(sc, speed=_round_speed(float(rng.uniform(lo, hi)), self.speed_resolution, lo, hi))
        return sc


@functools.lru_cache(maxsize=1024)
def _feasibility_filter(speed: float, level: float):
    """One RSCA filter per (speed, level), reused by every feasibility check in this process. It
    uses the fixed terminal sets only (``reference_paths="never"``): the paper's acceptance test
    ("the MPC at k = 0 is feasible"), so the paper and traffic families stay what they were."""
    from .design import design_rsca
    from .model import lateral_error_model
    from .rsca import RSCA

    return RSCA(design_rsca(lateral_error_model(speed), level), reference_paths="never")


def _start_is_feasible(sc: Scenario) -> bool:
    """The RSCA accepts the episode: a verified Controller plan exists from ``x0`` in some corridor
    (so a backup exists at k = 0); the same corridors as ``LaneKeepingAdapter`` builds (moving
    obstacles predicted from their speed ranges)."""
    from .constraints import LaneConstraints
    from .corridors import lane_corridors
    from .obstacles import car_positions
    from .rsca import InfeasibleStartError

    filt = _feasibility_filter(sc.speed, sc.disturbance_bound)
    ts = filt.design.model.ts
    steps = math.ceil(sc.length / (sc.speed * ts)) + 1
    s = car_positions(steps, sc.speed, ts)
    zb = filt.design.Z_box
    obstacles = tuple(sorted(sc.obstacles, key=lambda o: o.s))  # the env's order
    try:
        alts = lane_corridors(
            LaneConstraints(), ts, sc.speed, steps, obstacles, psi=sc.speed * sc.kappa(s), min_width=zb.ub[0] - zb.lb[0]
        )
        filt.reset(np.array(sc.x0, dtype=float), alts)
    except InfeasibleStartError:
        return False
    return True


def paper_scenarios(
    n: int = 120,
    seed: int = 0,
    *,
    check_feasible: bool = True,
    speed_resolution: float = 0.1,
    callback: Callable[[int], None] | None = None,
):
    """``n`` scenarios of the paper's Sec. VI: disturbance levels 1e-2 / 1e-3 / 1e-4 in equal thirds.

    With ``check_feasible`` each draw is kept only if the RSCA is feasible at k = 0 (the paper's
    "initial conditions are selected such that the MPC at k = 0 is feasible"); rejected draws are
    redrawn from the same stream, so the result is a deterministic function of ``(n, seed)``.
    Each scenario's ``meta`` holds its index, level, obstacle size and the number of redraws.
    ``callback(i)`` is called after scenario ``i`` is drawn (a progress bar; drawing 10,000 takes
    minutes, mostly the shield's check of each start).
    """
    return _scenario_set(n, seed, sample_paper_scenario, "paper", check_feasible, speed_resolution, callback)


def _scenario_set(
    n: int,
    seed: int,
    sample: Callable[[np.random.Generator, float, float], Scenario],
    family: str,
    check_feasible: bool | None,
    speed_resolution: float,
    callback: Callable[[int], None] | None,
) -> list[Scenario]:
    """``n`` draws of ``sample`` from one stream seeded by ``seed``, levels 1e-2 / 1e-3 / 1e-4 in
    equal thirds, named ``"{family}-{seed}-{i}"``. ``check_feasible``: keep a draw only where the
    RSCA accepts its start, redrawing from the same stream (``meta["redraws"]`` counts them);
    ``None``: the family is never filtered (no ``redraws`` in ``meta``)."""
    if not (isinstance(n, int) and n > 0):
        raise ValueError(f"n must be a positive integer, got {n!r}")
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        level = PAPER_LEVELS[min(3 * i // n, 2)]
        redraws = 0
        while True:
            sc = sample(rng, level, speed_resolution)
            if not check_feasible or _start_is_feasible(sc):
                break
            redraws += 1
            if redraws > 100:
                raise RuntimeError(f"{family} scenario {i}: no feasible start in 100 draws")
        meta = {**sc.meta, "index": i, "level": level}
        if check_feasible is not None:
            meta["redraws"] = redraws
        out.append(replace(sc, name=f"{family}-{seed}-{i}", meta=meta))
        if callback is not None:
            callback(i)
    return out


LAYOUTS = ("both-sides", "edge-hugging", "staggered", "gap")
_HALF = 8.0  # m, the road's half width (LaneConstraints().road_half_width)


def _lateral(rng: np.random.Generator, width: float, side: float) -> float:
    """An offset (m) on ``side`` (+1 left, -1 right) keeping the obstacle on the road."""
    return side * float(rng.uniform(width / 2 + 0.5, _HALF - width / 2))


def sample_multi_obstacle_scenario(
    rng: np.random.Generator, level: float, speed_resolution: float = 0.1, layout: str | None = None
) -> Scenario:
    """One layout of 2-4 obstacles (widths U(0.5, 2.5) m, lengths U(1, 10) m), speed U(5, 20) m/s.

    ``layout`` (random when ``None``):

    - "both-sides": obstacles alternating left and right of the centre line, 15-60 m apart;
    - "edge-hugging": one obstacle touching a road edge and a centred one beside or after it;
    - "staggered": obstacles whose longitudinal extents overlap, offset on both sides;
    - "gap": two obstacles side by side leaving a gap of U(1.5, 7) m between them (narrow gaps
      are refused), plus 0-2 more further on.

    The first obstacle starts U(40, 80) m ahead of the car (on the centre line).
    """
    kind = str(rng.choice(LAYOUTS)) if layout is None else layout
    if kind not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    speed = _round_speed(float(rng.uniform(5.0, 20.0)), speed_resolution, 5.0, 20.0)
    s = float(rng.uniform(40.0, 80.0))
    n = int(rng.integers(2, 5))
    obs: list[Obstacle] = []

    def size() -> tuple[float, float]:
        return float(rng.uniform(0.5, 2.5)), float(rng.uniform(1.0, 10.0))

    if kind == "both-sides":
        side = float(rng.choice([-1.0, 1.0]))
        for _ in range(n):
            w, length = size()
            obs.append(Obstacle.centered(s, length, w, _lateral(rng, w, side)))
            s += length + float(rng.uniform(15.0, 60.0))
            side = -side
    elif kind == "edge-hugging":
        w, length = size()
        side = float(rng.choice([-1.0, 1.0]))
        obs.append(Obstacle.centered(s, length, w, side * (_HALF - w / 2)))
        for _ in range(n - 1):
            w2, length2 = size()
            s2 = s + float(rng.uniform(-length2, length + 30.0))
            obs.append(Obstacle.centered(s2, length2, w2, float(rng.uniform(-1.0, 1.0))))
            s = max(s, s2)
    elif kind == "staggered":
        side = float(rng.choice([-1.0, 1.0]))
        for _ in range(n):
            w, length = size()
            obs.append(Obstacle.centered(s, length, w, _lateral(rng, w, side)))
            s += float(rng.uniform(0.3, 1.0)) * length  # the next one starts before this one ends
            side = -side
    else:  # "gap"
        gap = float(rng.uniform(1.5, 7.0))
        centre = float(rng.uniform(-(_HALF - gap / 2 - 1.0), _HALF - gap / 2 - 1.0))
        w1, l1 = size()
        w2, _ = size()
        obs.append(Obstacle(s, l1, centre + gap / 2, min(centre + gap / 2 + w1, _HALF)))
        obs.append(Obstacle(s, l1, max(centre - gap / 2 - w2, -_HALF), centre - gap / 2))
        s += l1
        for _ in range(n - 2):
            w, length = size()
            s += float(rng.uniform(15.0, 60.0))
            obs.append(Obstacle.centered(s, length, w, _lateral(rng, w, float(rng.choice([-1.0, 1.0])))))
            s += length
    return Scenario(
        speed=speed,
        disturbance_bound=level,
        obstacles=tuple(obs),
        meta={"layout": kind, "obstacles": len(obs)},
    )


def multi_obstacle_scenarios(n: int = 120, seed: int = 0, *, speed_resolution: float = 0.1) -> list[Scenario]:
    """``n`` multi-obstacle layouts (``sample_multi_obstacle_scenario``), levels 1e-2 / 1e-3 / 1e-4
    in equal thirds, layouts drawn uniformly. Not filtered: the shield refuses what it cannot
    guarantee (a blocked road, a gap narrower than the tube), and evaluations report that rate.
    Each scenario's ``meta`` holds its index, level, layout and number of obstacles.
    """
    return _scenario_set(n, seed, sample_multi_obstacle_scenario, "multi", None, speed_resolution, None)


LANES = (-4.0, 0.0, 4.0)  # m: the 16 m road as three 4 m lanes (the ego's in the middle) and 2 m shoulders
CAR = (4.5, 1.8)  # m: length and width of the other cars


def sample_traffic_scenario(rng: np.random.Generator, level: float, speed_resolution: float = 0.1) -> Scenario:
    """1-3 slower cars ahead (4.5 m x 1.8 m boxes), one per lane of ``LANES``, the ego's lane (the
    centre line, where Pure Pursuit drives) taken with probability 0.6. Each car's speed is a
    fraction U(0.3, 0.9) of the ego's, with a range ±U(0.05, 0.2) of the ego's speed around it
    (within [0, 1] x the ego's): the shield is robust to any speed history in that range. Rears
    start U(15, 80) m ahead; the episode lasts 15 s of the ego's driving (at least 200 m).
    """
    speed = _round_speed(float(rng.uniform(5.0, 20.0)), speed_resolution, 5.0, 20.0)
    n = int(rng.integers(1, 4))
    lanes = [0.0] if rng.random() < 0.6 else []
    lanes += [float(v) for v in rng.permutation([v for v in LANES if v not in lanes])][: n - len(lanes)]
    cars = []
    for lane in lanes[:n]:
        f = float(rng.uniform(0.3, 0.9))
        half = float(rng.uniform(0.05, 0.2))
        lo, hi = max(0.0, f - half) * speed, min(1.0, f + half) * speed
        cars.append(
            Obstacle.centered(float(rng.uniform(15.0, 80.0)), *CAR, lane, speed=f * speed, speed_range=(lo, hi))
        )
    return Scenario(
        speed=speed,
        disturbance_bound=level,
        obstacles=tuple(cars),
        road_length=max(200.0, 15.0 * speed),
        meta={"layout": "traffic", "obstacles": len(cars), "in_ego_lane": 0.0 in lanes[:n]},
    )


def traffic_scenarios(
    n: int = 120,
    seed: int = 0,
    *,
    check_feasible: bool = True,
    speed_resolution: float = 0.1,
    callback: Callable[[int], None] | None = None,
) -> list[Scenario]:
    """``n`` traffic scenarios (``sample_traffic_scenario``), levels 1e-2 / 1e-3 / 1e-4 in thirds;
    with ``check_feasible`` each is kept only where a verified safe continuation exists from the
    start (the RSCA accepts it), redrawn from the same stream otherwise (deterministic in
    ``(n, seed)``; ``meta["redraws"]`` counts them)."""
    return _scenario_set(n, seed, sample_traffic_scenario, "traffic", check_feasible, speed_resolution, callback)


def sample_slalom_scenario(rng: np.random.Generator, level: float, speed_resolution: float = 0.1) -> Scenario:
    """3-6 gates alternating sides: each an obstacle from a road edge reaching U(4, 10) m across
    (a gap of 6-12 m on the other side), U(2, 6) m long, U(30, 60) m apart; speed U(5, 20) m/s.
    No fixed lateral band is free along the whole road, so only terminal conditions that follow
    the road can accept it (issue 24)."""
    speed = _round_speed(float(rng.uniform(5.0, 20.0)), speed_resolution, 5.0, 20.0)
    s, side = float(rng.uniform(40.0, 70.0)), float(rng.choice([-1.0, 1.0]))
    obs = []
    for _ in range(int(rng.integers(3, 7))):
        reach, length = float(rng.uniform(4.0, 10.0)), float(rng.uniform(2.0, 6.0))
        inner = side * (_HALF - reach)
        obs.append(Obstacle(s, length, min(inner, side * _HALF), max(inner, side * _HALF)))
        s += length + float(rng.uniform(30.0, 60.0))
        side = -side
    return Scenario(
        speed=speed, disturbance_bound=level, obstacles=tuple(obs), meta={"layout": "slalom", "obstacles": len(obs)}
    )


def sample_gap_scenario(rng: np.random.Generator, level: float, speed_resolution: float = 0.1) -> Scenario:
    """1-3 gaps, each between two obstacles side by side leaving U(2.7, 4) m (the car's 1.8 m plus
    a tube of 0.7 m and a little), at a lateral offset within ±5 m, U(3, 10) m long and U(40, 80) m
    apart; speed U(5, 20) m/s. The car must be at the gap's position while it passes."""
    speed = _round_speed(float(rng.uniform(5.0, 20.0)), speed_resolution, 5.0, 20.0)
    s = float(rng.uniform(40.0, 70.0))
    obs = []
    n = int(rng.integers(1, 4))
    for _ in range(n):
        gap, centre, length = float(rng.uniform(2.7, 4.0)), float(rng.uniform(-5.0, 5.0)), float(rng.uniform(3.0, 10.0))
        obs.append(Obstacle(s, length, centre + gap / 2, _HALF))
        obs.append(Obstacle(s, length, -_HALF, centre - gap / 2))
        s += length + float(rng.uniform(40.0, 80.0))
    return Scenario(
        speed=speed, disturbance_bound=level, obstacles=tuple(obs), meta={"layout": "gap", "obstacles": len(obs)}
    )


def sample_dense_scenario(rng: np.random.Generator, level: float, speed_resolution: float = 0.1) -> Scenario:
    """5-8 obstacles close together: widths U(0.5, 2.5) m, lengths U(1, 5) m, U(8, 25) m apart,
    centres anywhere on the road; speed U(5, 15) m/s."""
    speed = _round_speed(float(rng.uniform(5.0, 15.0)), speed_resolution, 5.0, 15.0)
    s = float(rng.uniform(40.0, 70.0))
    obs = []
    for _ in range(int(rng.integers(5, 9))):
        w, length = float(rng.uniform(0.5, 2.5)), float(rng.uniform(1.0, 5.0))
        obs.append(Obstacle.centered(s, length, w, float(rng.uniform(-(_HALF - w / 2), _HALF - w / 2))))
        s += length + float(rng.uniform(8.0, 25.0))
    return Scenario(
        speed=speed, disturbance_bound=level, obstacles=tuple(obs), meta={"layout": "dense", "obstacles": len(obs)}
    )


def sample_boxed_in_scenario(rng: np.random.Generator, level: float, speed_resolution: float = 0.1) -> Scenario:
    """The ego boxed in: slower cars in both neighbouring lanes of ``LANES`` (rears U(-2, 30) m
    ahead, speeds U(0.6, 0.95) x the ego's, ranges ±U(0.02, 0.1) x), and a slower car U(40, 90) m
    ahead in the ego's lane with probability 0.5; 15 s of driving (at least 200 m)."""
    speed = _round_speed(float(rng.uniform(8.0, 20.0)), speed_resolution, 8.0, 20.0)
    lanes = [LANES[0], LANES[2]] + ([LANES[1]] if rng.random() < 0.5 else [])
    cars = []
    for lane in lanes:
        f, half = float(rng.uniform(0.6, 0.95)), float(rng.uniform(0.02, 0.1))
        rear = float(rng.uniform(40.0, 90.0)) if lane == LANES[1] else float(rng.uniform(-2.0, 30.0))
        lo, hi = max(0.0, f - half) * speed, min(1.0, f + half) * speed
        cars.append(Obstacle.centered(rear, *CAR, lane, speed=f * speed, speed_range=(lo, hi)))
    return Scenario(
        speed=speed,
        disturbance_bound=level,
        obstacles=tuple(cars),
        road_length=max(200.0, 15.0 * speed),
        meta={"layout": "boxed-in", "obstacles": len(cars), "in_ego_lane": len(lanes) == 3},
    )


def slalom_scenarios(n: int = 120, seed: int = 0, *, speed_resolution: float = 0.1) -> list[Scenario]:
    """``n`` slaloms (``sample_slalom_scenario``), levels 1e-2 / 1e-3 / 1e-4 in thirds, not filtered."""
    return _scenario_set(n, seed, sample_slalom_scenario, "slalom", None, speed_resolution, None)


def gap_scenarios(n: int = 120, seed: int = 0, *, speed_resolution: float = 0.1) -> list[Scenario]:
    """``n`` narrow-gap layouts (``sample_gap_scenario``), levels in thirds, not filtered."""
    return _scenario_set(n, seed, sample_gap_scenario, "gap", None, speed_resolution, None)


def dense_scenarios(n: int = 120, seed: int = 0, *, speed_resolution: float = 0.1) -> list[Scenario]:
    """``n`` dense layouts (``sample_dense_scenario``), levels in thirds, not filtered."""
    return _scenario_set(n, seed, sample_dense_scenario, "dense", None, speed_resolution, None)


def boxed_in_scenarios(n: int = 120, seed: int = 0, *, speed_resolution: float = 0.1) -> list[Scenario]:
    """``n`` boxed-in traffic scenarios (``sample_boxed_in_scenario``), levels in thirds, not filtered."""
    return _scenario_set(n, seed, sample_boxed_in_scenario, "boxed-in", None, speed_resolution, None)


SAMPLERS = {
    "paper": sample_paper_scenario,
    "multi": sample_multi_obstacle_scenario,
    "traffic": sample_traffic_scenario,
    "slalom": sample_slalom_scenario,
    "gap": sample_gap_scenario,
    "dense": sample_dense_scenario,
    "boxed-in": sample_boxed_in_scenario,
}
FAMILIES = {
    "slalom": slalom_scenarios,
    "gap": gap_scenarios,
    "dense": dense_scenarios,
    "boxed-in": boxed_in_scenarios,
}  # the unfiltered families of issue 24 by name (evaluate.py and train.py --scenarios)
