"""Traffic on the racetrack: every other vehicle's declared envelope and predicted occupancy along
the centre line, the ego's own progress interval and footprint, the track's holes as static
obstacles, and the breach check (``RacetrackTraffic``, a part of ``HighwayRacetrackAdapter``;
``racetrack.py``'s module docstring states the envelope). Over one lap of the polyline
(``track.Track``): lengths along s are scaled for curvature, and projections' jumps are allowed for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np

from ...obstacles import Obstacle, Occupancy
from ...sets import Box
from .track import Track

__all__ = ["RacetrackTraffic"]


@dataclass(frozen=True)
class _Vehicle:
    """The envelope of one other vehicle: its lane's e_y extent, its length, its speed range."""

    y_min: float
    y_max: float
    length: float
    speed_range: tuple[float, float]


class RacetrackTraffic:
    """The traffic half of ``HighwayRacetrackAdapter`` (a mixin: it reads the adapter's track, foot
    point, speed, caps and shield boxes, declared here for type checkers)."""

    track: Track | None
    max_heading_error: float
    vehicle_heading_error: float
    lateral_margin: float
    progress_tolerance: float
    speed_margin: float
    max_steps: int
    ego_breach: bool
    _X_psi: np.ndarray
    _car_s: tuple[np.ndarray, np.ndarray] | None
    _envelopes: list[_Vehicle]
    _holes: list[Obstacle]
    _obstacles: list[Obstacle]
    _occupancy: Occupancy | None

    if TYPE_CHECKING:  # the adapter's own methods this half calls

        def _foot_point(self, env: gym.Env) -> tuple[float, float, float]: ...
        def speed(self, env: gym.Env) -> float: ...
        def policy_period(self, env: gym.Env) -> float: ...
        def edge_limit(self, env: gym.Env) -> float: ...
        def psi_max(self, env: gym.Env) -> float: ...
        def frame_tilt(self, env: gym.Env) -> float: ...
        def frame_margin(self, env: gym.Env) -> float: ...
        def _course_bound(self, env: gym.Env) -> float: ...
        def shield_boxes(self, env: gym.Env, frame_margin: bool = True) -> tuple[Box, Box]: ...

    def _others(self, env: gym.Env) -> list:
        ego = env.unwrapped.vehicle
        return [v for v in env.unwrapped.road.vehicles if v is not ego]

    def along_extent(self, length: float, width: float, lateral: float) -> float:
        """Length (m) along the centre line's arc length s that a ``length`` x ``width`` rectangle
        (m) covers, centred at s(c), at any tilt, while every point of it lies within ``lateral``
        (m) of the centre line: ``2 (rho / (1 - kappa lateral) + j)`` with ``rho`` the half
        diagonal, ``kappa`` the track's ``kappa_bound`` and ``j`` its ``projection_jump(lateral)``.

        Proof: the segment from the centre c to a corner p has length <= rho and lies in the
        rectangle (convex), so |e| <= ``lateral`` along it; s moves by ``ds = t . dp / (1 - kappa e)``
        (t the centre line's tangent) between the projection's jumps, hence
        ``|s(p) - s(c)| <= rho / (1 - kappa lateral) + j``. On a curve a car's corners on the inside
        reach further along s than its length: unscaled lengths left it by up to 0.56 m on the
        17.2 m-radius curve (``tests/test_highway_racetrack.py`` checks the corners on a grid)."""
        tr = self.track
        k = tr.kappa_bound
        if not k * lateral < 1.0:
            raise ValueError(f"a footprint {lateral:.2f} m off the centre line passes its centre of curvature")
        return 2.0 * (0.5 * math.hypot(length, width) / (1.0 - k * lateral) + tr.projection_jump(lateral))

    def _ego_extent(self, env: gym.Env) -> tuple[float, float]:
        """The ego's length along the centre line (``along_extent``) and its width across it (m),
        at its worst tilt (a frame's included, ``frame_tilt``) and anywhere in the shield's X."""
        veh = type(env.unwrapped.vehicle)
        t = self.max_heading_error + abs(float(self._X_psi[1])) * self.psi_max(env) + self.frame_tilt(env)
        width = veh.WIDTH + veh.LENGTH * math.sin(t)
        return self.along_extent(veh.LENGTH, veh.WIDTH, self.edge_limit(env) + width / 2), width

    def _vehicle_envelopes(self, env: gym.Env) -> list[_Vehicle]:
        """Each other vehicle's declared envelope, from its state at the reset."""
        out, w = [], self.track.lane_width
        t = self.vehicle_heading_error
        for v in self._others(env):
            lane_centre = (int(v.lane_index[2]) - 0.5) * w  # lane 0 at -w/2, lane 1 at +w/2
            half = float(v.WIDTH) / 2 + float(v.LENGTH) / 2 * math.sin(t) + self.lateral_margin
            length = self.along_extent(float(v.LENGTH), float(v.WIDTH), abs(lane_centre) + half)
            # its speed along the centre line, at its lane's offset: v / (1 - kappa e_lane)
            off = abs(lane_centre) + self.track.deviation + self.lateral_margin
            tol = self.progress_tolerance
            f_lo = (1.0 - tol) / (1.0 + self.track.kappa_bound * off)
            f_hi = (1.0 + tol) / (1.0 - self.track.kappa_bound * off)
            lo = max(0.0, float(v.speed) - self.speed_margin) * f_lo
            hi = (float(v.speed) + self.speed_margin) * f_hi
            out.append(_Vehicle(lane_centre - half, lane_centre + half, length, (lo, hi)))
        return out

    def _hole_obstacles(self, env: gym.Env) -> list[Obstacle]:
        """The track's holes (``Track.holes``, strips of the road highway-env counts as off-road) as
        static obstacles on every lap the episode can reach, avoided by the CoG only (clearance 0)."""
        tr = self.track
        s0 = self._foot_point(env)[0]
        laps = math.ceil(self.speed(env) * self.policy_period(env) * (self.max_steps + 1) / tr.length) + 1
        out = []
        first = math.floor(s0 / tr.length)
        fm = self.frame_margin(env)  # the CoG between instants
        for lap in range(first, first + laps + 1):
            for a, b, lo, hi in tr.holes:
                out.append(Obstacle(lap * tr.length + a, b - a, lo - fm, hi + fm, clearance=0.0))
        return out

    def _rears(self, env: gym.Env) -> np.ndarray:
        """Each other vehicle's rear along the centre line (m), unwrapped next to the ego's s."""
        s_ego, tr = self._foot_point(env)[0], self.track
        out = []
        for v, env_v in zip(self._others(env), self._envelopes, strict=True):
            s_mod = tr.project(v.position)[0]
            s = s_mod + round((s_ego - s_mod) / tr.length) * tr.length
            out.append(s - env_v.length / 2)
        return np.array(out, dtype=float)

    def _car_interval(self, env: gym.Env, k: int, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """The ego's CoG along the centre line at steps 0..n_steps-1 as an interval from step k: every
        progress ``v cos(e_psi + beta) / (1 - kappa e_y)`` allowed by X x U (the physical course
        angle, steady cornering included), curvature at most the largest within 15 m of the nominal
        path (the track's ``kappa_bound`` where the progress may be further from it), widened by the
        projection's jumps (``Track.projection_jump``); intersected with the interval predicted a
        step before (the progress lies in both)."""
        s, _, _ = self._foot_point(env)
        v, ts, tr = self.speed(env), self.policy_period(env), self.track
        X, _ = self.shield_boxes(env)
        e, c = float(X.ub[0]), math.cos(min(self._course_bound(env), math.pi / 2))
        m = n_steps - k
        nom = v * ts * np.arange(m)  # the nominal progress (m) from s

        def progress(kap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            fast = np.concatenate([[0.0], np.cumsum(v * ts / (1.0 - kap * e))[:-1]])
            slow = np.concatenate([[0.0], np.cumsum(v * ts * c / (1.0 + kap * e))[:-1]])
            return slow, fast

        # step i's progress is governed by the curvature between lo_i and hi_{i+1}: the largest
        # within 15 m of the nominal path where the widest spread (at kappa_bound everywhere) keeps
        # that range inside the window, the track's kappa_bound beyond
        slow, fast = progress(np.full(m, tr.kappa_bound))
        spread = np.maximum(fast - nom, nom - slow)
        reach = np.concatenate([spread[1:], [np.inf]]) + v * ts
        kap = np.where(reach <= 15.0, tr.max_abs_curvature_near(s + nom, 15.0), tr.kappa_bound)
        slow, fast = progress(kap)
        j = tr.projection_jump(e)  # the measured s against a smooth one, at the start and here
        lo, hi = np.full(n_steps, s), np.full(n_steps, s)
        lo[k:], hi[k:] = s + slow - j, s + fast + j
        lo[k] = hi[k] = s
        prev = self._car_s
        if prev is not None and prev[0].shape == lo.shape:
            # the progress lies in both predictions, so their intersection: each step's interval
            # only shrinks, and the corridors it cuts only grow (a refresh keeps the candidate)
            lo_i, hi_i = np.maximum(lo[k:], prev[0][k:]), np.minimum(hi[k:], prev[1][k:])
            if np.all(lo_i <= hi_i):
                lo[k:], hi[k:] = lo_i, hi_i
            else:  # the car left its own progress prediction: the model failed, reported as a breach
                self.ego_breach = True
        self._car_s = (lo, hi)
        return lo, hi

    def assumption_breach(self, env: gym.Env, k: int) -> bool:
        """A vehicle outside its envelope: its rear outside the predicted interval, or out of its
        lane; or the ego outside its own progress prediction (``ego_breach``)."""
        if self.ego_breach:
            self.ego_breach = False  # reported once, on the step it was found
            return True
        if len(self._obstacles) == len(self._holes) or self._occupancy is None or k >= self._occupancy.rear.shape[1]:
            return False
        off_lane = False
        for v, ev in zip(self._others(env), self._envelopes, strict=True):
            lat = self.track.project(v.position)[1]
            half = float(v.WIDTH) / 2
            target = getattr(v, "target_lane_index", v.lane_index)
            declared = round((ev.y_min + ev.y_max) / 2 / self.track.lane_width + 0.5)
            off_lane |= not (ev.y_min <= lat - half and lat + half <= ev.y_max) or int(target[2]) != declared
        vehicles = slice(len(self._holes), None)
        rears = self._rears(env)  # projects every vehicle onto the track: once
        inside = (rears >= self._occupancy.rear[vehicles, k]) & (rears <= self._occupancy.rear_max[vehicles, k])
        return off_lane or not bool(np.all(inside))

    def obstacle_distance(self, env: gym.Env) -> float | None:
        if not self._others(env):
            return None
        rears = self._rears(env)
        front = self._foot_point(env)[0] + float(type(env.unwrapped.vehicle).LENGTH) / 2
        ahead = rears[rears > front - 1e-9] - front
        return float(ahead.min()) if ahead.size else None


def _over_frames(car_s: tuple[np.ndarray, np.ndarray], occ: Occupancy | None):
    """The ego's CoG interval and the obstacles' occupancy at step t widened to the steps t - 1 and
    t + 1 (T,), so that wherever the car and an obstacle may meet at a frame between two instants,
    both instants' rows constrain e_y (progress only grows: the hull of three intervals is the
    outer ends). With ``frame_margin`` on e_y this covers every simulation frame."""
    lo, hi = car_s
    lo_h, hi_h = lo.copy(), hi.copy()
    lo_h[1:] = np.minimum(lo[1:], lo[:-1])
    hi_h[:-1] = np.maximum(hi[:-1], hi[1:])
    if occ is None:
        return (lo_h, hi_h), None
    rear, front = occ.rear.copy(), occ.front.copy()
    rear[:, 1:] = np.minimum(occ.rear[:, 1:], occ.rear[:, :-1])
    front[:, :-1] = np.maximum(occ.front[:, :-1], occ.front[:, 1:])
    return (lo_h, hi_h), Occupancy(rear, front, occ.rear_max, occ.t0)
