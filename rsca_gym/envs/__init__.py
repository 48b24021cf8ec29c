"""Gymnasium environments; importing registers ``rsca_gym/LaneKeeping-v1`` (and ``-v0``, the old
observation layout)."""

from gymnasium.envs.registration import register, registry

from .lane_keeping import LaneEpisodeSpec, LaneKeepingEnv

ENV_ID = "rsca_gym/LaneKeeping-v1"  # moving obstacles; the observation shows the next one's relative speed
ENV_ID_V0 = "rsca_gym/LaneKeeping-v0"  # the static-obstacle observation layout (10 + preview entries)

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="rsca_gym.envs.lane_keeping:LaneKeepingEnv")
if ENV_ID_V0 not in registry:
    register(
        id=ENV_ID_V0, entry_point="rsca_gym.envs.lane_keeping:LaneKeepingEnv", kwargs={"observe_obstacle_speed": False}
    )

__all__ = ["ENV_ID", "ENV_ID_V0", "LaneEpisodeSpec", "LaneKeepingEnv"]
