"""Constraint data of the lane-keeping problem (paper Sections III and VI), in SI units."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .sets import Box

__all__ = ["LaneConstraints"]


@dataclass(frozen=True)
class LaneConstraints:
    """Road and actuator limits.

    ``road_half_width`` R/2 (m), ``vehicle_width`` w (m), bounds on ``|de_y|`` (m/s),
    ``|e_psi|`` (rad), ``|de_psi|`` given as ``yaw_rate_factor / ts`` (rad/s, the paper's
    pi/(3 ts)), ``|delta|`` (rad), and the safe-reference band width ``epsilon`` (m).
    """

    road_half_width: float = 8.0
    vehicle_width: float = 1.8
    max_lateral_rate: float = 10.0
    max_heading_error: float = math.pi / 2
    yaw_rate_factor: float = math.pi / 3
    max_steering: float = 34 * math.pi / 180
    epsilon: float = 0.5

    def __post_init__(self) -> None:
        for name in (
            "road_half_width",
            "vehicle_width",
            "max_lateral_rate",
            "max_heading_error",
            "yaw_rate_factor",
            "max_steering",
            "epsilon",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"LaneConstraints.{name} must be positive and finite, got {v!r}")
        if self.edge_limit <= self.epsilon:
            raise ValueError(f"road too narrow: R/2 - w/2 = {self.edge_limit} m must exceed epsilon = {self.epsilon} m")

    @property
    def edge_limit(self) -> float:
        """``R/2 - w/2``: largest |e_y| (m) that keeps the car on the road."""
        return self.road_half_width - self.vehicle_width / 2

    def state_box(self, ts: float, ey_lb: float | None = None, ey_ub: float | None = None) -> Box:
        """X as a box over ``[e_y, de_y, e_psi, de_psi]``; e_y bounds default to the road edges."""
        r = np.array([self.edge_limit, self.max_lateral_rate, self.max_heading_error, self.yaw_rate_factor / ts])
        lb, ub = -r.copy(), r.copy()
        if ey_lb is not None:
            lb[0] = ey_lb
        if ey_ub is not None:
            ub[0] = ey_ub
        return Box(lb, ub)

    def input_box(self) -> Box:
        """U: ``|delta| <= max_steering`` (rad)."""
        return Box(np.array([-self.max_steering]), np.array([self.max_steering]))

    def safe_band(self, ts: float, side: str, edge_margin: float = 0.0) -> Box:
        """State box of a terminal set: e_y in the epsilon-band next to a road edge.

        Paper (Sec. V-A): the band between the safe-reference lines, ``R/2 - w/2 - epsilon <= e_y
        <= R/2 - w/2`` (upper side). ``edge_margin`` moves the band inwards by the tube's extent in
        e_y, so the band is measured from the *tightened* edge and the terminal set lies in X ⊖ Z.
        """
        sign = _side_sign(side)
        hi = self.edge_limit - edge_margin
        lo = hi - self.epsilon
        if lo <= -hi:
            raise ValueError(f"edge margin {edge_margin} m leaves no room for a band of width {self.epsilon} m")
        return self.state_box(ts, *(lo, hi) if sign > 0 else (-hi, -lo))

    def band_at(self, ts: float, centre: float) -> Box:
        """State box of a terminal set around the safe reference e_y = ``centre`` (m): the band
        ``|e_y - centre| <= epsilon / 2`` (the centre line's band for ``centre = 0``)."""
        half = self.epsilon / 2
        if not abs(centre) + half <= self.edge_limit:
            raise ValueError(f"a band around e_y = {centre} m does not fit the road (|e_y| <= {self.edge_limit} m)")
        return self.state_box(ts, centre - half, centre + half)

    def safe_reference(self, side: str, edge_margin: float = 0.0) -> np.ndarray:
        """``x_sr`` (4,): the centre of ``safe_band``: e_y = ±(R/2 - w/2 - edge_margin - epsilon/2)."""
        sign = _side_sign(side)
        return np.array([sign * (self.edge_limit - edge_margin - self.epsilon / 2), 0.0, 0.0, 0.0])


def _side_sign(side: str) -> float:
    if side == "upper":
        return 1.0
    if side == "lower":
        return -1.0
    raise ValueError(f"side must be 'upper' or 'lower', got {side!r}")
