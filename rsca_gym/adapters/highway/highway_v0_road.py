"""highway-v0's road read from its lanes: straight, parallel, adjacent lanes along +x of one width
(highway-env's ``RoadNetwork.straight_road_network`` with angle 0), for ``HighwayEnvAdapter``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["StraightRoad", "straight_road"]


@dataclass(frozen=True)
class StraightRoad:
    """``y_c`` the centre line's y, ``half_width`` from it to either outer lane edge, ``x_start`` /
    ``x_end`` where the lanes begin and end, ``lane_centres`` (y, ascending); all in m."""

    y_c: float
    half_width: float
    x_start: float
    x_end: float
    lane_centres: tuple[float, ...]


def straight_road(network) -> StraightRoad:
    """The ``StraightRoad`` of a highway-env road network; ``ValueError`` naming what differs for
    any other road (a curve, lanes across x, lanes of two widths, a gap between lanes)."""
    from highway_env.road.lane import StraightLane

    lanes = [lane for ts in network.graph.values() for ls in ts.values() for lane in ls]
    if not lanes or not all(isinstance(lane, StraightLane) for lane in lanes):
        raise ValueError("HighwayEnvAdapter needs a road of straight lanes (highway-v0's straight_road_network)")
    width = float(lanes[0].width)
    for lane in lanes:
        if float(lane.start[1]) != float(lane.end[1]) or float(lane.end[0]) <= float(lane.start[0]):
            raise ValueError("HighwayEnvAdapter needs lanes along +x (highway-v0's road with angle 0)")
        if float(lane.width) != width:
            raise ValueError("HighwayEnvAdapter needs lanes of one width")
    ys = sorted(float(lane.start[1]) for lane in lanes)
    if len(set(ys)) != len(ys) or np.any(np.abs(np.diff(ys) - width) > 1e-9):
        raise ValueError(f"HighwayEnvAdapter needs adjacent lanes {width} m apart, got lane centres at y = {ys}")
    return StraightRoad(
        y_c=0.5 * (ys[0] + ys[-1]),
        half_width=0.5 * (ys[-1] - ys[0]) + width / 2,
        x_start=max(float(lane.start[0]) for lane in lanes),
        x_end=min(float(lane.end[0]) for lane in lanes),
        lane_centres=tuple(ys),
    )
