"""Adapters for highway-env (https://github.com/Farama-Foundation/HighwayEnv).

- ``HighwayLaneKeepingAdapter``: ``lane-keeping-v0`` (a dynamic bicycle on a sine lane);
- ``HighwayRacetrackAdapter``: ``racetrack-v0`` (a kinematic car on a closed two-lane track, with
  IDM traffic predicted as moving obstacles);
- ``HighwayEnvAdapter``: ``highway-v0`` with ``ContinuousAction`` (steering certified, the speed
  kept in a band by clipping the acceleration, D proven); in traffic the fail-safe shield below is
  the RSCA's guard (``highway_v0_traffic``);
- ``FollowingWrapper`` / ``FollowingShield``: ``highway-v0`` *with* its traffic, a fail-safe shield
  of its own: the ego changes lanes only where the cars behind can stop and can always brake to a
  stop behind the IDM cars ahead, certified by replaying the ego exactly and the cars as envelopes
  (``following``);
- ``estimate_disturbance_box``: D measured from one-step residuals of an exploration driver;
- ``fit_racetrack_model``: the racetrack's model fitted minimax, D from held-out episodes.

Shared pieces (the exact steering map, the policy period, the measurement) are in ``common``,
each env's geometry and model in its own module; ``idm_envelope`` bounds highway-env's IDM cars
on straight roads (their longitudinal envelopes, which ``following`` uses).
"""

from .common import HighwayAdapter, estimate_disturbance_box
from .following import FollowingShield, FollowingWrapper
from .highway_v0 import HighwayEnvAdapter, HighwayEnvExploration
from .lane_keeping import ExplorationPolicy, HighwayLaneKeepingAdapter, LaneTable, highway_vehicle_params
from .racetrack import DEFAULT_RACETRACK_D, HighwayRacetrackAdapter
from .racetrack_fit import RacetrackExploration, RacetrackFit, fit_racetrack_model
from .track import Track

__all__ = [
    "DEFAULT_RACETRACK_D",
    "ExplorationPolicy",
    "FollowingShield",
    "FollowingWrapper",
    "HighwayAdapter",
    "HighwayEnvAdapter",
    "HighwayEnvExploration",
    "HighwayLaneKeepingAdapter",
    "HighwayRacetrackAdapter",
    "LaneTable",
    "RacetrackExploration",
    "RacetrackFit",
    "Track",
    "estimate_disturbance_box",
    "fit_racetrack_model",
    "highway_vehicle_params",
]
